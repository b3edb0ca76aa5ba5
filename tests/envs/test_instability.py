"""A diverged MuJoCo simulation ends the episode as failed-to-run, on every MuJoCo suite; no MUJOCO_LOG.TXT."""

import pytest

from fabrivla_rl.collectors import CollectConfig, RunBuffer, build_plan, collect
from fabrivla_rl.policies.loading import load_collection_policy

SUITES = [("mt50", "reach-v3"), ("d1t", None), ("libero-safety", None)]


@pytest.mark.parametrize(("suite", "task"), SUITES, ids=[s for s, _ in SUITES])
def test_an_unstable_simulation_fails_the_episode_with_the_warning_and_writes_no_log(
    suite, task, tmp_path, monkeypatch
):
    from fabrivla_rl.envs.suite import get_suite

    monkeypatch.chdir(tmp_path)  # MuJoCo's default handler would write MUJOCO_LOG.TXT here
    task = task or get_suite(suite).tasks[0]
    split = "eval" if "eval" in get_suite(suite).layouts.ranges else "test"
    plan = build_plan(suite, [task], 1, splits=(split,), conditions=("nominal", "tests.envs.unstable:nan_at@7"))
    loaded = load_collection_policy("expert", suite=suite)
    config = CollectConfig(image_size=32, max_episode_steps=30, workers=1)
    collect(plan, tmp_path / "run", loaded.module, config, progress=False)
    rows = {r.condition: r for r in RunBuffer(tmp_path / "run").episode_rows()}
    clean, broken = rows["nominal"], rows["tests.envs.unstable:nan_at@7"]
    assert not clean.failed and clean.error is None
    assert broken.failed and not broken.success and "The simulation is unstable" in broken.error
    assert "QPOS" in broken.error or "QVEL" in broken.error or "QACC" in broken.error
    assert broken.length < 30  # it ended there, not after MuJoCo's reset
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
