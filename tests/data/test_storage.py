"""Storage schema 2: commit digests checked on resume, schema-1 refusal and migration."""

import json
import subprocess
import sys
from dataclasses import asdict

import pytest
import torch

from fabrivla_rl.cli import main
from fabrivla_rl.collectors import CollectConfig, DemoConfig, build_plan, collect, collect_demos
from fabrivla_rl.data import DemoDataset, RunBuffer
from fabrivla_rl.data.decision_table import COLUMNS, decision_rows
from fabrivla_rl.data.migrate import migrate
from fabrivla_rl.envs.rendering import DEFAULT_PRESET
from fabrivla_rl.errors import DataError
from fabrivla_rl.policies import NoisyExpertPolicy
from tests.toy_suite import REFERENCE, TASKS

TOY = CollectConfig(image_size=16, thumbnail_size=8, workers=1)


def toy_run(out):
    plan = build_plan(REFERENCE, "all", 2)
    return collect(plan, out, NoisyExpertPolicy(REFERENCE, 4, noise_std=0.05), TOY, progress=False)


def test_one_writer_fills_every_column():
    rows = decision_rows(prefix=torch.zeros(2, 3, 2), seed=torch.tensor([5, 6]), radius=torch.ones(2, 3, 2))
    assert [c for c in COLUMNS if c != "thumbnail"] == list(rows.keys())
    assert (
        rows["max_radius"].tolist() == [1.0, 1.0] and rows["score"].isnan().all() and rows["item"].tolist() == [-1, -1]
    )


def test_resume_reruns_an_episode_whose_files_changed_after_commit(tmp_path):
    out = tmp_path / "run"
    toy_run(out)
    buffer = RunBuffer(out)
    before = {r.item: asdict(r) for r in buffer.episode_rows()}
    (out / "episodes" / "000001" / "episode.json").write_text('{"item": 1, "su')  # truncated
    memmap = next((out / "episodes" / "000002" / "decisions").rglob("prefix.memmap"))
    memmap.write_bytes(b"\0" * memmap.stat().st_size)  # same size, other bytes
    summary = toy_run(out)
    assert sorted(summary["corrupt"]) == [1, 2] and summary["ran"] == 2 and summary["already_done"] == 2
    after = {r.item: asdict(r) for r in buffer.episode_rows()}
    assert after == before  # rerun exactly as before (seeded)
    assert len(list(out.glob("episodes/.corrupt-*"))) == 2
    assert toy_run(out)["corrupt"] == {}


def test_demo_resume_reruns_a_corrupt_episode(tmp_path, capsys):
    config = DemoConfig(TASKS, suite=REFERENCE, split="dev", episodes=1, image_size=16, image_stride=2, workers=0)
    collect_demos(config, tmp_path, progress=False)
    meta = next(tmp_path.glob("episodes/reach-left/*/meta.json"))
    meta.write_text("{")
    collect_demos(config, tmp_path, progress=False)
    assert "1 committed episode(s) changed after their commit" in capsys.readouterr().out
    assert len([r for r in DemoDataset(tmp_path).records() if r.kept]) == 2


def _downgrade_run(root):
    """Rewrite a schema-2 run as schema 1 wrote it (MT50 only: no suite, no task table, no digests)."""
    meta = json.loads((root / "run.json").read_text())
    meta = {k: v for k, v in meta.items() if k not in ("suite", "tasks")} | {"schema_version": 1}
    (root / "run.json").write_text(json.dumps(meta))
    plan = json.loads((root / "plan.json").read_text())
    plan = {"version": 1, "items": [{k: v for k, v in it.items() if k != "suite"} for it in plan["items"]]}
    (root / "plan.json").write_text(json.dumps(plan))
    for episode in (root / "episodes").glob("[0-9]*"):
        row = json.loads((episode / "episode.json").read_text())
        (episode / "episode.json").write_text(json.dumps({k: v for k, v in row.items() if k != "suite"}))
        (episode / ".digest").unlink()


def test_schema_1_buffers_are_refused_with_the_command_that_converts_them(tmp_path):
    run_dir, demos = tmp_path / "run", tmp_path / "demos"
    plan = build_plan("mt50", ["reach-v3"], 2)
    collect(
        plan,
        run_dir,
        NoisyExpertPolicy("mt50", 5),
        CollectConfig(cameras=(), max_episode_steps=15, workers=1),
        progress=False,
    )
    collect_demos(
        DemoConfig(("reach-v3",), episodes=1, cameras=(), max_episode_steps=15, keep_failed=True, workers=0),
        demos,
        progress=False,
    )
    reference = RunBuffer(run_dir).decisions_frame()
    _downgrade_run(run_dir)
    manifest = json.loads((demos / "manifest.json").read_text())
    (demos / "manifest.json").write_text(json.dumps({"schema_version": 1, "settings": manifest["settings"]}))
    result = subprocess.run(
        [sys.executable, "-m", "fabrivla_rl.cli", "collect", "--tasks", "reach-v3", "--out", str(run_dir)],
        capture_output=True,
        text=True,
    )
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and f"fabrivla-rl migrate {run_dir}" in lines[0]
    for path, read in (
        (run_dir, lambda: RunBuffer(run_dir).episode_rows()),
        (demos, lambda: DemoDataset(demos).records()),
    ):
        with pytest.raises(DataError, match=f"storage schema 1 .* fabrivla-rl migrate {path}"):
            read()
        assert main(["migrate", str(path)]) == 0
    migrated = RunBuffer(run_dir)
    assert migrated.record()["suite"] == "mt50" and {r.suite for r in migrated.episode_rows()} == {"mt50"}
    frame = migrated.decisions_frame()
    assert (
        list(frame["task"]) == list(reference["task"])
        and (frame["prefix"].map(lambda a: a.sum()) == reference["prefix"].map(lambda a: a.sum())).all()
    )
    assert migrated.verify() == {}  # migration wrote commit digests
    assert DemoDataset(demos).tasks[0] == "button-press-v3" and len(DemoDataset(demos).records()) == 1
    with pytest.raises(DataError, match="not a schema-1 run"):
        migrate(run_dir, "mt50", [])


def test_render_presets_are_recorded_and_old_records_mean_legacy(tmp_path):
    out = tmp_path / "run"
    plan = build_plan("mt50", ["reach-v3"], 1)
    config = CollectConfig(image_size=16, max_episode_steps=5, workers=1, render_preset="fast")
    collect(plan, out, NoisyExpertPolicy("mt50", 5), config, progress=False)
    assert RunBuffer(out).settings()["render_preset"] == "fast"
    with pytest.raises(DataError, match="render_preset: 'fast' -> 'legacy'"):
        collect(
            plan,
            out,
            NoisyExpertPolicy("mt50", 5),
            CollectConfig(image_size=16, max_episode_steps=5, workers=1, render_preset="legacy"),
            progress=False,
        )
    # a run recorded before presets existed was rendered with legacy: resuming it with legacy is the same run
    meta = json.loads((out / "run.json").read_text())
    del meta["settings"]["render_preset"]
    (out / "run.json").write_text(json.dumps(meta))
    legacy = CollectConfig(image_size=16, max_episode_steps=5, workers=1, render_preset="legacy")
    assert collect(plan, out, NoisyExpertPolicy("mt50", 5), legacy, progress=False)["already_done"] == 1
    demos = DemoConfig(("reach-v3",), episodes=1, image_size=16, max_episode_steps=5, keep_failed=True, workers=0)
    collect_demos(demos, tmp_path / "demos", progress=False)
    assert (
        DemoDataset(tmp_path / "demos").manifest()["settings"]["render_preset"] == demos.render_preset == DEFAULT_PRESET
    )
