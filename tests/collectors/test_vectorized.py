"""The vectorized backend: one batched simulator, one plan item per sub-env slot.

Run against the synthetic stand-in of ManiSkill's batched API (tests/synthetic_maniskill.py),
whose sub-envs are independent and whose layouts depend on the seed alone, as the suite
arranges for ManiSkill: so a vectorized run must give the same buffers, row for row, as
running every episode alone.
"""

import subprocess
import sys

import pytest
import torch
from tensordict.nn import TensorDictSequential

from fabrivla_rl.collectors import CollectConfig, build_plan, collect
from fabrivla_rl.collectors.backends import choose_backend
from fabrivla_rl.data import RunBuffer
from fabrivla_rl.data.decision_table import TIMING_COLUMNS
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.policies import NoisyExpertPolicy, RandomChunkPolicy
from fabrivla_rl.policies.jcac import Calibration, JCACModule, ScaleHeadConfig, make_head
from tests import synthetic_maniskill
from tests.synthetic_maniskill import REFERENCE

CONFIG = dict(image_size=16, thumbnail_size=8)
TASKS = ["PickCube-v1", "PushCube-v1"]


def same_buffers(a: RunBuffer, b: RunBuffer) -> None:
    da, db = a.decisions().exclude(*TIMING_COLUMNS), b.decisions().exclude(*TIMING_COLUMNS)
    assert da.shape == db.shape
    for key in da.keys(True, True):
        assert torch.equal(da.get(key).nan_to_num(-7), db.get(key).nan_to_num(-7)), key
    rows = lambda run: [(r.item, r.success, r.length, r.decisions, r.error) for r in run.episode_rows()]  # noqa: E731
    assert rows(a) == rows(b)


@pytest.mark.parametrize("policy", ["expert", "random"])
def test_a_vectorized_run_equals_every_episode_run_alone(tmp_path, policy):
    plan = build_plan(REFERENCE, TASKS, 5)  # 5 episodes per task on 3 slots: slots are reused mid-run
    module = NoisyExpertPolicy(REFERENCE, 5, noise_std=0.3) if policy == "expert" else RandomChunkPolicy(REFERENCE, 5)
    vectorized = CollectConfig(**CONFIG, workers=3, layout="vectorized")
    assert choose_backend(vectorized) == "vectorized"
    collect(plan, tmp_path / "alone", module, CollectConfig(**CONFIG), progress=False)
    summary = collect(plan, tmp_path / "vectorized", module, vectorized, progress=False)
    assert summary["ran"] == len(plan)
    alone, batched = RunBuffer(tmp_path / "alone"), RunBuffer(tmp_path / "vectorized")
    same_buffers(alone, batched)
    lengths = {r.length for r in batched.episode_rows()}
    assert len(lengths) > 1  # episodes of different lengths ended in different slots at different decisions
    if policy == "expert":
        assert 0 < sum(r.success for r in batched.episode_rows()) < len(plan)


def test_jcac_attached_after_the_policy_gets_the_same_radii_as_running_alone(tmp_path):
    torch.manual_seed(0)  # a random MLP head on the random policy's 8-entry state summaries
    head = make_head(ScaleHeadConfig(kind="mlp", context_dim=8, state_dim=8, n_exec=5, action_dim=7, mlp_hidden=16))
    calibration = Calibration(
        alpha="1/10", n=99, q_hat=2.5, sigma_min=1e-3, head="random-mlp", calibration_fingerprint="test"
    )
    policy = TensorDictSequential(RandomChunkPolicy(REFERENCE, 5), JCACModule(head, calibration))
    plan = build_plan(REFERENCE, ["PickCube-v1"], 4)
    collect(plan, tmp_path / "alone", policy, CollectConfig(**CONFIG), progress=False)
    collect(
        plan, tmp_path / "vectorized", policy, CollectConfig(**CONFIG, workers=3, layout="vectorized"), progress=False
    )
    alone, batched = (RunBuffer(tmp_path / name).decisions() for name in ("alone", "vectorized"))
    assert torch.isfinite(batched["radius"]).all() and (batched["radius"] > 0).all()
    # a head evaluated on a batch of three rounds differently in the last bits from one row at a time
    assert torch.allclose(alone["radius"], batched["radius"], rtol=1e-5)
    assert torch.equal(alone["prefix"], batched["prefix"])


def test_a_simulator_failure_ends_the_running_episodes_and_the_run_goes_on(tmp_path, monkeypatch):
    built = []

    class FailsOnce(synthetic_maniskill.SyntheticManiSkill):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs, fail_at_step=7 if not built else None)
            built.append(self)

    monkeypatch.setattr(synthetic_maniskill, "SyntheticManiSkill", FailsOnce)
    plan = build_plan(REFERENCE, ["PickCube-v1"], 6)
    collect(
        plan,
        tmp_path / "run",
        RandomChunkPolicy(REFERENCE, 5),
        CollectConfig(**CONFIG, workers=2, layout="vectorized"),
        progress=False,
    )
    rows = RunBuffer(tmp_path / "run").episode_rows()
    failed = [r for r in rows if r.failed]
    assert len(rows) == 6 and len(failed) == 2  # the two episodes running when the simulator failed
    assert all("PhysX GPU error: simulated failure" in r.error for r in failed)
    assert len(built) == 2 and built[0].closed  # the broken simulator was closed and a new one built


def test_what_the_vectorized_layout_cannot_run_is_refused_before_anything_runs(tmp_path):
    vectorized = dict(**CONFIG, workers=2, layout="vectorized")
    policy = RandomChunkPolicy(REFERENCE, 5)
    cases = [
        (build_plan("mt50", ["reach-v3"], 1), {}, "suite mt50 has no batched simulator"),
        (build_plan(REFERENCE, TASKS, 1, conditions=["state-noise@0.05"]), {}, "state-noise@0.05 act on one env"),
        (build_plan(REFERENCE, TASKS, 1), {"latency_steps": 2}, "cannot run a latency budget"),
        (build_plan(REFERENCE, TASKS, 1), {"reference_fraction": 0.5}, "cannot run expert references"),
        (build_plan(REFERENCE, TASKS, 1), {"backend": "ray"}, "cannot be combined with the Ray backend"),
    ]
    for plan, extra, message in cases:
        with pytest.raises(ConfigurationError, match=message):
            collect(plan, tmp_path / "refused", policy, CollectConfig(**vectorized, **extra), progress=False)
        assert not (tmp_path / "refused").exists()
    with pytest.raises(ConfigurationError, match="unknown layout 'gpu'; choose batched, per-env, vectorized"):
        CollectConfig(layout="gpu")


def test_the_cli_runs_the_vectorized_layout_and_explains_a_missing_simulator_in_one_line(tmp_path):
    base = [
        sys.executable,
        "-m",
        "fabrivla_rl.cli",
        "collect",
        "--policy",
        "random",
        "--tasks",
        "PickCube-v1",
        "--episodes",
        "2",
        "--layout",
        "vectorized",
        "--workers",
        "2",
        "--no-progress",
    ]
    ok = subprocess.run(
        [*base, "--suite", REFERENCE, "--image-size", "16", "--out", str(tmp_path / "ok")],
        capture_output=True,
        text=True,
    )
    assert ok.returncode == 0, ok.stderr
    assert "one batched simulator per task, 2 sub-env slot(s)" in ok.stdout and "| PickCube-v1 |" in ok.stdout
    real = subprocess.run(
        [*base, "--suite", "maniskill", "--out", str(tmp_path / "real")], capture_output=True, text=True
    )
    if real.returncode == 0:
        pytest.skip("this machine runs ManiSkill3's GPU simulation")
    lines = real.stderr.strip().splitlines()
    assert real.returncode == 2 and len(lines) == 1 and lines[0].startswith("fabrivla-rl collect: error: ManiSkill3")
