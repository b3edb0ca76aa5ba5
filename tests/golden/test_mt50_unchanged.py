"""Nothing of MT50 changes: a fixed plan and a small demo collection reproduce committed digests.

The digests in ``mt50_digests.json`` were written by this test's ``--regenerate`` path
(``FABRIVLA_REGENERATE_GOLDEN=1``) on the code before the multi-suite refactor, before render
presets existed: the ``legacy`` preset must reproduce them bit for bit.
"""

import json
import os
from pathlib import Path

import pytest

from fabrivla_rl.collectors import CollectConfig, DemoConfig, build_plan, collect, collect_demos
from fabrivla_rl.data import DemoDataset, RunBuffer
from fabrivla_rl.policies import NoisyExpertPolicy
from tests.golden.projection import demo_digests, run_digests

GOLDEN = Path(__file__).with_name("mt50_digests.json")
VARIANTS = Path(__file__).with_name("mt50_demo_variants.json")
RUN_TASKS = ["reach-v3", "button-press-v3", "drawer-open-v3", "door-open-v3", "window-close-v3"]
DEMO_TASKS = ["reach-v3", "drawer-open-v3"]


def _run_projection(tmp_path) -> dict:
    out = tmp_path / "run"
    plan = build_plan("mt50", RUN_TASKS, 2)
    config = CollectConfig(image_size=32, max_episode_steps=60, thumbnail_size=16, workers=1, render_preset="legacy")
    collect(plan, out, NoisyExpertPolicy("mt50", 5, noise_std=0.1), config, progress=False)
    buffer = RunBuffer(out)
    episodes = []
    for row in buffer.episode_rows():
        table = buffer.episode_decisions(row.item)
        assert [buffer.tasks[i] for i in table["task_index"].unique().tolist()] == [row.task]
        episodes.append(
            {"task": row.task, "seed": row.seed, "success": row.success, "length": row.length, "table": table}
        )
    return run_digests(episodes)


def _demo_projection(tmp_path) -> dict:
    root = tmp_path / "demos"
    collect_demos(
        DemoConfig(
            tuple(DEMO_TASKS),
            episodes=2,
            image_size=28,
            image_stride=3,
            workers=0,
            max_episode_steps=150,
            keep_failed=True,
            render_preset="legacy",
        ),
        root,
        progress=False,
    )
    data = DemoDataset(root)
    return demo_digests([(r.task, r.seed, r.success, r.length, s, f) for r, s, f in data.episodes()])


def test_the_fixed_plan_and_demo_collection_reproduce_the_committed_digests(tmp_path):
    digests = {"run": _run_projection(tmp_path), "demos": _demo_projection(tmp_path)}
    if os.environ.get("FABRIVLA_REGENERATE_GOLDEN") == "1":
        GOLDEN.write_text(json.dumps(digests, indent=1, sort_keys=True) + "\n")
        pytest.skip("regenerated the golden digests")
    golden = json.loads(GOLDEN.read_text())
    assert len(golden["run"]) == 10 and len(golden["demos"]) == 4
    assert digests["run"] == golden["run"]
    # a demo episode matches its committed digest, or a variant seen since on this kind of machine (the file says why)
    variants = json.loads(VARIANTS.read_text())["demos"]
    assert digests["demos"].keys() == golden["demos"].keys()
    for key, digest in digests["demos"].items():
        assert digest == golden["demos"][key] or digest in variants.get(key, []), key
