"""Closed-loop collection of a run plan: determinism across layouts, atomicity, crashes, tables."""

import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict

import pytest
import torch
from tensordict.nn import TensorDictSequential

from fabrivla_rl.collectors import CollectConfig, RunBuffer, build_plan, collect
from fabrivla_rl.data.run_buffer import TIMING_COLUMNS
from fabrivla_rl.errors import DataError
from fabrivla_rl.policies import NoisyExpertPolicy
from tests.collectors.conftest import jcac_for_expert

TASKS = ["reach-v3", "button-press-v3"]
SMALL = dict(image_size=32, max_episode_steps=100, thumbnail_size=8)


def expert_with_jcac():
    return TensorDictSequential(NoisyExpertPolicy("mt50", 5, noise_std=0.1), jcac_for_expert())


def run(tmp_path, name, policy=None, plan=None, **config):
    out = tmp_path / name
    plan = plan or build_plan("mt50", TASKS, 2)
    collect(plan, out, policy or expert_with_jcac(), CollectConfig(**(SMALL | config)), progress=False)
    return RunBuffer(out)


def assert_same_buffers(a: RunBuffer, b: RunBuffer):
    assert [asdict(r) for r in a.episode_rows()] == [asdict(r) for r in b.episode_rows()]
    da, db = a.decisions().exclude(*TIMING_COLUMNS), b.decisions().exclude(*TIMING_COLUMNS)
    assert set(da.keys(True, True)) == set(db.keys(True, True))
    for key in da.keys(True, True):
        x, y = da.get(key), db.get(key)
        assert torch.equal(x, y) or (x.is_floating_point() and torch.allclose(x, y, rtol=0, atol=0, equal_nan=True)), (
            key
        )


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """Expert + noise + JCAC, one worker."""
    return run(tmp_path_factory.mktemp("ref"), "one_worker", workers=1)


@pytest.fixture(scope="module")
def expert_reference(tmp_path_factory):
    """Expert + noise alone, one worker: its rows do not depend on the batch they were computed in.

    (A JCAC head evaluated on a batch of two rounds differently from one row at a time, so
    runs with JCAC are identical only for the same batch layout.)
    """
    return run(
        tmp_path_factory.mktemp("ref"), "expert_one_worker", NoisyExpertPolicy("mt50", 5, noise_std=0.1), workers=1
    )


def test_decision_rows_agree_with_their_episode_rows(reference):
    rows = reference.episode_rows()
    assert [r.item for r in rows] == list(range(4)) and all(not r.failed for r in rows)
    for row in rows:
        table = reference.episode_decisions(row.item)
        steps = table["executed_steps"]
        assert len(table) == row.decisions > 1
        assert table["decision"].tolist() == list(range(row.decisions))
        assert (table["item"] == row.item).all() and (table["seed"] == row.seed).all()
        assert int(steps.sum()) == row.length
        assert table["step"].tolist() == torch.cat([torch.zeros(1, dtype=torch.long), steps.cumsum(0)[:-1]]).tolist()
        assert (steps[:-1] == 5).all()  # only the last decision may stop early
        assert bool(table["prefix_success"].any()) == row.success
        if row.success:
            assert not table["prefix_success"][:-1].any()  # the episode ends at its first success
            assert row.first_success_step == row.length
        assert row.max_radius == pytest.approx(float(table["max_radius"].max()))
        assert row.max_radius_first_k == pytest.approx(float(table["max_radius"][: row.first_k].max()))
        assert torch.allclose(table["radius"], 2.5 * table["sigma"])  # q̂ σ
        assert (table["executed"].abs() <= 1).all()
        assert torch.equal(table["executed"][:-1], table["prefix"][:-1].clamp(-1, 1))


def test_loaders_give_tensordicts_frames_and_a_replay_buffer(reference):
    decisions, episodes = reference.decisions(), reference.episodes()
    assert len(decisions) == int(episodes["decisions"].sum())
    assert decisions["thumbnail", "corner2"].shape[1:] == (3, 8, 8)
    assert decisions["thumbnail", "corner2"].dtype == torch.uint8
    frame = reference.decisions_frame()
    assert len(frame) == len(decisions) and {"prefix", "max_radius", "latency_s", "item"} <= set(frame.columns)
    assert frame["prefix"].iloc[0].shape == (5, 4)
    assert list(frame["task"].unique()) == TASKS and list(frame["condition"].unique()) == ["nominal"]
    ep = reference.episodes_frame()
    assert list(ep["task"]) == ["reach-v3", "reach-v3", "button-press-v3", "button-press-v3"]
    sample = reference.replay_buffer().sample(6)
    assert sample["prefix"].shape == (6, 5, 4)


@pytest.mark.slow
def test_buffers_are_identical_for_one_and_two_workers_in_both_layouts(expert_reference, tmp_path):
    def expert():
        return NoisyExpertPolicy("mt50", 5, noise_std=0.1)

    assert_same_buffers(expert_reference, run(tmp_path, "batched", expert(), workers=2, layout="batched"))
    assert_same_buffers(expert_reference, run(tmp_path, "per_env", expert(), workers=2, layout="per-env"))


@pytest.mark.slow
def test_ray_backend_writes_the_same_buffers(reference, tmp_path):
    # expert + noise + JCAC: Ray workers, like the one-worker reference, query one row at a time
    assert_same_buffers(reference, run(tmp_path, "ray_jcac", workers=2, backend="ray"))


@pytest.mark.slow
def test_learned_tiny_policy_gives_identical_buffers_for_the_same_layout(tmp_path):
    from fabrivla_rl.policies.fabrivla import FabriVLA, FabriVLAPolicy, preset
    from fabrivla_rl.policies.fabrivla.processor import word_tokenizer

    torch.manual_seed(0)
    model = FabriVLA(preset("tiny"))
    model.action_norm.fit(torch.tensor([[-1.0] * 4, [1.0] * 4]))
    model.state_norm.fit(torch.tensor([[-0.5, 0.3, 0.0, -1.0], [0.5, 0.9, 0.3, 1.0]]))
    policy = FabriVLAPolicy(model, word_tokenizer(256))
    plan = build_plan("mt50", ["reach-v3"], 3)
    kwargs = dict(n_exec=model.config.n_exec, cameras=model.config.cameras, image_size=32, max_episode_steps=30)
    a = run(tmp_path, "a", policy, plan, workers=2, **kwargs)
    b = run(tmp_path, "b", policy, plan, workers=2, **kwargs)
    assert len(a.episode_rows()) == 3
    assert a.decisions()["context"].shape[-1] == model.config.width
    assert_same_buffers(a, b)


def test_an_env_that_raises_fails_its_episode_and_the_run_goes_on(tmp_path):
    plan = build_plan("mt50", ["reach-v3"], 2, conditions=["nominal", "fault@12"])
    buffer = run(tmp_path, "faulty", plan=plan, workers=1)
    rows = {r.item: r for r in buffer.episode_rows()}
    assert sorted(rows) == [0, 1, 2, 3]
    for item, row in rows.items():
        if plan[item].condition == "nominal":
            assert not row.failed and row.error is None and row.success
        else:
            assert (table := buffer.episode_decisions(item))["condition_index"].unique().tolist() == [1]
            assert row.failed and not row.success
            assert "InjectedFault: injected fault at control step 12" in row.error
            assert table["executed_steps"].tolist() == [5, 5, 0] and row.length == 10


def test_resuming_with_other_settings_is_refused(tmp_path):
    run(tmp_path, "r", plan=build_plan("mt50", ["reach-v3"], 1), workers=1)
    with pytest.raises(DataError, match="other settings"):
        run(tmp_path, "r", plan=build_plan("mt50", ["reach-v3"], 1), workers=1, n_exec=3)
    with pytest.raises(DataError, match="another plan"):
        run(tmp_path, "r", plan=build_plan("mt50", ["reach-v3"], 2), workers=1)


def test_video_renders_every_control_step_and_leaves_the_episode_unchanged(tmp_path):
    import imageio.v3 as iio

    plan = build_plan("mt50", ["reach-v3", "drawer-open-v3"], 1, conditions=("nominal", "displace@15:0.05:0.0"))
    expert = NoisyExpertPolicy("mt50", 5, noise_std=0.1)  # per-row outputs: bit-equal whatever the batching
    videos = run(tmp_path, "video", expert, plan=plan, workers=1, video=True, max_episode_steps=60)
    for row in videos.episode_rows():
        path = tmp_path / "video" / "videos" / f"{row.item:06d}.mp4"
        frames = iio.imread(path)
        assert frames.shape[0] == row.length + 1  # the reset frame, then one per control step
        assert frames.shape[1:] == (32, 32, 3)
        assert iio.immeta(path)["fps"] == 80  # Meta-World's control rate
    # rendering every step leaves the episodes what they are without video, bit for bit
    assert_same_buffers(videos, run(tmp_path, "plain", expert, plan=plan, workers=1, max_episode_steps=60))


@pytest.mark.slow
def test_sigkill_mid_run_then_resume_runs_every_episode_exactly_once(tmp_path):
    out = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "fabrivla_rl.cli",
        "collect",
        "--tasks",
        "reach-v3,button-press-v3,drawer-open-v3",
        "--episodes",
        "3",
        "--image-size",
        "32",
        "--max-steps",
        "100",
        "--workers",
        "2",
        "--out",
        str(out),
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    buffer = RunBuffer(out)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / "episodes").exists() and len(buffer.committed()) >= 2:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    survived = buffer.committed()
    assert 2 <= len(survived) < 9, "the kill must land mid-run"
    for row in buffer.episode_rows():  # every stored episode is complete
        table = buffer.episode_decisions(row.item)
        assert len(table) == row.decisions and int(table["executed_steps"].sum()) == row.length
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    rows = buffer.episode_rows()
    assert sorted(r.item for r in rows) == list(range(9))
    assert len(buffer.decisions()) == sum(r.decisions for r in rows)
    assert not list((out / "episodes").glob(".tmp-*"))


@pytest.mark.slow
def test_a_worker_that_dies_fails_its_episode_and_the_run_goes_on(tmp_path):
    """crash@12 kills the worker process (like a segfault): suspects are rerun alone, the culprit is marked."""
    plan = build_plan("mt50", ["reach-v3"], 2, conditions=["nominal", "crash@12"])
    buffer = run(
        tmp_path, "crashing", NoisyExpertPolicy("mt50", 5, noise_std=0.1), plan, workers=2, max_episode_steps=60
    )
    rows = {r.item: r for r in buffer.episode_rows()}
    assert sorted(rows) == [0, 1, 2, 3]
    for item, row in rows.items():
        if plan[item].condition == "nominal":  # innocent bystanders complete when rerun
            assert not row.failed and row.decisions > 0
        else:
            assert row.failed and row.decisions == 0 and not row.success
            assert "worker process died" in row.error
    assert len(buffer.decisions()) == sum(r.decisions for r in rows.values())


def test_the_progress_bar_counts_decisions_before_the_first_episode_ends(tmp_path, monkeypatch, capsys):
    import re

    from fabrivla_rl.collectors import closed_loop_collector

    monkeypatch.setattr(closed_loop_collector, "PROGRESS_REFRESH_S", 0.0)
    plan = build_plan("mt50", ["reach-v3"], 1)
    out = tmp_path / "bar"
    expert = NoisyExpertPolicy("mt50", 5, noise_std=0.1)
    collect(plan, out, expert, CollectConfig(**(SMALL | {"max_episode_steps": 40})), progress=True)
    err = capsys.readouterr().err
    live = [int(n) for n in re.findall(r"0/1 \[[^\]]*decisions=(\d+)", err)]
    assert live and max(live) > 0  # decisions counted while the only episode was still running
    final = re.findall(r"1/1 \[[^\]]*decisions=(\d+)", err)
    assert final and int(final[-1]) == RunBuffer(out).episode_rows()[0].decisions
