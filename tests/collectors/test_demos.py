import json
import os

import pytest
import torch

from fabrivla_rl.collectors import DemoConfig, DemoDataset, collect_demos
from fabrivla_rl.collectors.demos import run_expert_episode
from fabrivla_rl.envs.seeds import SPLITS
from fabrivla_rl.envs.suites.mt50 import TASKS
from fabrivla_rl.errors import ConfigurationError, DataError

TASKS2 = ("reach-v3", "button-press-v3")


def _config(**kw):
    base = dict(tasks=TASKS2, episodes=2, image_size=32, image_stride=4, workers=0)
    return DemoConfig(**(base | kw))


def test_collect_store_and_load(tmp_path):
    rows = collect_demos(_config(), tmp_path, progress=False)
    assert [r["attempted"] for r in rows] == [2, 2]
    ds = DemoDataset(tmp_path)
    records = ds.records()
    assert {(r.task, r.seed) for r in records} == {(t, s) for t in TASKS2 for s in (0, 1)}
    for record, steps, frames in ds.episodes():
        T = record.length
        assert steps.batch_size == (T,) and record.success and record.first_success_step == T - 1
        assert torch.equal(steps["action"], steps["raw_action"].clamp(-1, 1))
        assert torch.equal(steps["step"], torch.arange(T))
        assert (steps["seed"] == record.seed).all() and (steps["task_index"] == TASKS.index(record.task)).all()
        assert steps["success"][-1].item() and not steps["success"][:-1].any()
        assert torch.equal(frames["step"], torch.arange(0, T, 4))
        assert frames["image", "corner2"].shape == (len(frames), 3, 32, 32)
        assert torch.equal(frames["step"][steps["frame_index"]], steps["step"] - steps["step"] % 4)
        # the state recorded at t is the one the expert acted on: it equals privileged[:4]
        assert torch.equal(steps["observation", "state"], steps["privileged", "observation"][:, :4].float())
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [r["succeeded"] for r in summary["rows"]] == [2, 2]
    assert "| reach-v3 | easy | 2 | 2 | 0 | 0 | 1.00 |" in (tmp_path / "summary.md").read_text()
    assert len(ds.replay_buffer()) == sum(r.length for r in records)


def test_frames_match_a_fresh_render(tmp_path):
    collect_demos(_config(tasks=("reach-v3",), episodes=1), tmp_path, progress=False)
    _, steps, frames = next(DemoDataset(tmp_path).episodes())
    again, again_frames = run_expert_episode(
        "reach-v3", 0, DemoConfig(("reach-v3",), image_size=32, image_stride=4).settings()
    )
    assert torch.equal(steps["privileged", "observation"], again["privileged", "observation"])
    assert torch.equal(frames["image", "corner2"], again_frames["image", "corner2"])


def test_resume_skips_committed_and_cleans_partial_writes(tmp_path):
    collect_demos(_config(episodes=1), tmp_path, progress=False)
    shard = tmp_path / "episodes" / "reach-v3" / "000000"
    stamp = os.stat(shard / "meta.json").st_mtime_ns
    partial = tmp_path / "episodes" / "reach-v3" / ".tmp-000001-dead"
    (partial / "steps").mkdir(parents=True)  # what a killed worker leaves behind
    rows = collect_demos(_config(episodes=2), tmp_path, progress=False)
    assert os.stat(shard / "meta.json").st_mtime_ns == stamp  # not rewritten
    assert not partial.exists()
    assert [r["attempted"] for r in rows] == [2, 2]
    assert len(DemoDataset(tmp_path).records()) == 4


def test_failed_episodes_are_discarded_by_default(tmp_path):
    rows = collect_demos(_config(tasks=("reach-v3",), max_episode_steps=3), tmp_path, progress=False)
    assert rows[0]["attempted"] == 2 and rows[0]["discarded"] == 2 and rows[0]["succeeded"] == 0
    assert list(DemoDataset(tmp_path).episodes()) == []
    with pytest.raises(DataError, match="no kept episodes"):
        DemoDataset(tmp_path).replay_buffer()
    kept = collect_demos(
        _config(tasks=("reach-v3",), max_episode_steps=3, keep_failed=True), tmp_path / "k", progress=False
    )
    assert kept[0]["discarded"] == 0 and len(list(DemoDataset(tmp_path / "k").episodes())) == 2


def test_mismatched_resume_and_bad_inputs_are_clear_errors(tmp_path):
    collect_demos(_config(tasks=("reach-v3",), episodes=1), tmp_path, progress=False)
    with pytest.raises(DataError, match="image_stride"):
        collect_demos(_config(tasks=("reach-v3",), episodes=1, image_stride=2), tmp_path, progress=False)
    with pytest.raises(DataError, match="not a demonstration dataset"):
        DemoDataset(tmp_path / "nothing").records()
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(DataError, match="corrupt manifest"):
        DemoDataset(tmp_path).records()
    with pytest.raises(ConfigurationError):
        _config(episodes=0)
    with pytest.raises(ConfigurationError, match="unknown camera"):
        collect_demos(_config(cameras=("nope",)), tmp_path / "c", progress=False)


def test_splits_choose_the_seeds(tmp_path):
    collect_demos(_config(tasks=("reach-v3",), split="calibration", episodes=1), tmp_path, progress=False)
    (record,) = DemoDataset(tmp_path).records()
    assert record.seed == SPLITS["calibration"].start and record.split == "calibration"


@pytest.mark.slow
def test_parallel_workers_write_the_same_episodes(tmp_path):
    collect_demos(_config(workers=0), tmp_path / "serial", progress=False)
    collect_demos(_config(workers=2), tmp_path / "parallel", progress=False)
    serial = {(r.task, r.seed): s for r, s, _ in DemoDataset(tmp_path / "serial").episodes()}
    parallel = {(r.task, r.seed): s for r, s, _ in DemoDataset(tmp_path / "parallel").episodes()}
    assert serial.keys() == parallel.keys()
    for key in serial:
        assert torch.equal(serial[key]["action"], parallel[key]["action"])


@pytest.mark.slow
def test_sigkill_mid_run_leaves_complete_episodes_and_resumes(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "demos"
    cmd = [
        sys.executable,
        "-m",
        "fabrivla_rl.cli",
        "collect-demos",
        "--tasks",
        "reach-v3,button-press-v3",
        "--episodes",
        "4",
        "--workers",
        "0",
        "--image-size",
        "32",
        "--out",
        str(out),
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120

    def committed() -> int:  # a commit's temporary sibling (``.tmp-*``, being fsync-ed) holds a meta.json too
        return sum(not p.parent.name.startswith(".") for p in out.glob("episodes/*/*/meta.json"))

    while time.time() < deadline and committed() < 2:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    ds = DemoDataset(out)
    partial = ds.records()
    assert 2 <= len(partial) < 8, "the kill should land mid-run"
    for record, steps, _frames in ds.episodes():  # every committed episode is complete and loadable
        assert len(steps) == record.length and steps["success"][-1].item()
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    final = ds.records()
    assert sorted((r.task, r.seed) for r in final) == [(t, s) for t in sorted(TASKS2) for s in range(4)]
    assert not list(out.glob("episodes/*/.tmp-*"))
