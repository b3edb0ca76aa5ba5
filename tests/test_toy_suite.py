"""A second suite defined in the tests runs through the whole pipeline without library changes.

plan -> parallel collect (batched, per-env spawned workers, Ray workers) -> buffers ->
evaluation report -> demonstrations -> expert-state decisions -> calibration, with the toy
suite's own task names in the tables and a run condition defined in a test module.
"""

import json

import pytest
import torch

from fabrivla_rl.collectors import CollectConfig, DemoConfig, build_plan, collect, collect_demos
from fabrivla_rl.data import DemoDataset, PlanItem, RunBuffer, RunPlan
from fabrivla_rl.data.decision_table import TIMING_COLUMNS
from fabrivla_rl.envs import get_suite, make_decision_env
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.pipelines.evaluation_report import report_from_run
from fabrivla_rl.policies import NoisyExpertPolicy
from fabrivla_rl.policies.jcac.decisions import expert_state_decisions
from tests.toy_suite import REFERENCE, TASKS

SCALED = "tests.toy_suite:scaled@0.5"
PERTURBED = "state-noise@0.05+delay@1+brightness@0.6"  # stacked built-in perturbations
CONFIG = dict(image_size=16, thumbnail_size=8)


def toy_plan():
    return build_plan(REFERENCE, "all", 2, conditions=["nominal", SCALED, PERTURBED])


def run(tmp_path, name, **config):
    out = tmp_path / name
    collect(
        toy_plan(),
        out,
        NoisyExpertPolicy(REFERENCE, 4, noise_std=0.05),
        CollectConfig(**(CONFIG | config)),
        progress=False,
    )
    return RunBuffer(out)


@pytest.fixture(scope="module")
def batched(tmp_path_factory):
    return run(tmp_path_factory.mktemp("toy"), "batched", workers=2)


def same_tables(a: RunBuffer, b: RunBuffer) -> None:
    da, db = a.decisions().exclude(*TIMING_COLUMNS), b.decisions().exclude(*TIMING_COLUMNS)
    for key in da.keys(True, True):
        assert torch.equal(da.get(key).nan_to_num(-7), db.get(key).nan_to_num(-7)), key
    assert [r.success for r in a.episode_rows()] == [r.success for r in b.episode_rows()]


def test_the_toy_suite_declares_a_fixed_layout_list_with_disjoint_splits():
    suite = get_suite(REFERENCE)
    assert suite.layouts.kind == "fixed" and suite.layouts.seed("eval", 0) == 36
    with pytest.raises(ConfigurationError, match="outside split 'eval'"):
        suite.layouts.seed("eval", 4)
    with pytest.raises(ConfigurationError, match="unknown toy point mass task 'reach-up'"):
        build_plan(REFERENCE, ["reach-up"], 1)
    mixed = [build_plan(REFERENCE, ["reach-left"], 1)[0], PlanItem(1, "mt50", "reach-v3", "eval", 0, 140000)]
    with pytest.raises(ConfigurationError, match="a run holds one suite"):
        RunPlan(mixed)


def test_an_env_without_executed_action_gets_the_adapter_and_the_general_path():
    env = make_decision_env(REFERENCE, "reach-left", image_size=(16, 16))
    assert type(env.transform[0]).__name__ == "RecordExecutedAction"
    td = env.reset()
    td["action"] = torch.tensor([[2.0, -0.5]] * 4)
    out = env.step(td)["next"]
    assert out["executor", "executed_steps"] == 4
    assert torch.equal(out["executor", "executed_actions"], torch.tensor([[1.0, -0.5]] * 4))  # clipped


def test_an_executor_over_an_env_without_executed_action_says_what_to_add():
    from torchrl.envs import TransformedEnv

    from fabrivla_rl.envs import ChunkExecutor
    from tests.toy_suite import PointMassEnv

    env = TransformedEnv(PointMassEnv("reach-left"), ChunkExecutor(4))
    with pytest.raises(ConfigurationError, match="put RecordExecutedAction"):
        env.reset()
    with pytest.raises(ConfigurationError, match="put RecordExecutedAction"):
        _ = env.observation_spec


def test_plan_to_buffers_with_the_suites_own_names(batched):
    record = batched.record()
    assert record["suite"] == REFERENCE and record["tasks"] == list(TASKS)
    frame = batched.decisions_frame()
    assert set(frame["task"]) == set(TASKS) and set(frame["condition"]) == {"nominal", SCALED, PERTURBED}
    assert {r.suite for r in batched.episode_rows()} == {REFERENCE}
    decisions = batched.decisions()
    assert decisions["prefix"].shape[1:] == (4, 2) and decisions["observed_state"].shape[1:] == (2,)
    assert decisions["thumbnail", "top"].shape[1:] == (3, 8, 8)
    rows = batched.episode_rows()
    assert all(not r.failed for r in rows) and sum(r.success for r in rows) >= 6
    scaled = [r for r in rows if r.condition == SCALED]
    for row in scaled:  # the condition built in each worker: the env received half the command
        table = batched.episode_decisions(row.item)
        full = table["executed_steps"] == 4
        assert torch.allclose(table["executed"][full], (0.5 * table["prefix"][full]).clamp(-1, 1))


def test_evaluation_report_uses_the_suites_groups(batched, tmp_path):
    report = report_from_run(batched, tmp_path, "noisy expert", {})
    assert set(report["groups"]) == {"left", "right"} and report["suite"] == "toy"
    assert report["tasks"]["reach-left"]["episodes"] == 6
    assert 0 <= report["average_of_groups"] <= 1
    assert json.loads((tmp_path / "eval.json").read_text())["groups"]["left"]["tasks"] == 1
    assert (tmp_path / "eval.png").stat().st_size > 1000


def test_demonstrations_and_expert_state_decisions(tmp_path):
    root = tmp_path / "demos"
    rows = collect_demos(
        DemoConfig(TASKS, suite=REFERENCE, split="test", episodes=3, image_size=16, image_stride=1, workers=0),
        root,
        progress=False,
    )
    assert [r["group"] for r in rows] == ["left", "right"] and all(r["succeeded"] == 3 for r in rows)
    data = DemoDataset(root)
    assert data.suite == REFERENCE and data.tasks == list(TASKS)
    table = expert_state_decisions(NoisyExpertPolicy(REFERENCE, 4, noise_std=0.0), data, n_exec=4, progress=False)
    assert len(table) == 6 and table["prefix"].shape[1:] == (4, 2)
    assert {data.tasks[i] for i in table["task_index"].tolist()} == set(TASKS)
    assert table["seed"].min() >= 32 and table["seed"].max() < 36  # the test split of the fixed list
    assert torch.isfinite(table["reference"]).all() and table["item"].eq(-1).all()
    # the noiseless expert's prefix repeats its action, which is also what the demonstration executed next
    assert torch.allclose(table["prefix"][:, 0], table["reference"][:, 0].clamp(-1, 1), atol=1e-6)


def test_perturbed_episodes_store_what_the_policy_saw_and_the_truth(batched, tmp_path):
    frame = batched.decisions_frame()
    noisy = frame[frame["condition"] == PERTURBED]
    clean = frame[frame["condition"] == "nominal"]
    gap = lambda f: max(abs(a - b).max() for a, b in zip(f["observed_state"], f["true_state"]))  # noqa: E731
    assert gap(clean) == 0 and 0 < gap(noisy) < 0.3  # noisy observed state; the true one beside it
    rows = batched.decisions()
    shown = rows["thumbnail", "top"][torch.tensor([c == PERTURBED for c in frame["condition"]])]
    assert shown.max() <= round(255 * 0.6)  # thumbnails show the frames after brightness
    same_tables(batched, run(tmp_path, "one_worker", workers=1))  # the same buffers from one worker


@pytest.mark.slow
def test_spawned_per_env_workers_rebuild_the_suite_and_condition_from_the_plan(batched, tmp_path):
    same_tables(batched, run(tmp_path, "per_env", workers=2, layout="per-env"))


@pytest.mark.slow
def test_ray_workers_rebuild_the_suite_and_condition_from_the_plan(batched, tmp_path):
    same_tables(batched, run(tmp_path, "ray", workers=2, backend="ray"))


def test_the_compact_tables_hold_the_buffers_scalars_without_time_and_rewrite_identically(batched, tmp_path):
    from fabrivla_rl.data.tables import read_table, write_tables

    first, second = write_tables(batched.root, tmp_path / "a"), write_tables(batched.root, tmp_path / "b")
    assert [p.name for p in first] == ["run.episodes.parquet", "run.decisions.parquet"]
    assert [p.read_bytes() for p in first] == [p.read_bytes() for p in second]  # same run, same bytes
    episodes, decisions = (read_table(p) for p in first)
    expected = batched.episodes_frame()
    assert episodes[["item", "task", "condition", "success", "length", "decisions"]].equals(
        expected[["item", "task", "condition", "success", "length", "decisions"]]
    )
    frame = batched.decisions_frame()
    import numpy as np

    from fabrivla_rl.data.tables import ARRAY_LIMIT

    sizes = {c: np.size(frame[c].iloc[0]) for c in frame.columns}
    kept = {c for c, n in sizes.items() if c != "latency_s" and n <= ARRAY_LIMIT}
    assert set(decisions.columns) == kept  # scalars and small arrays; no time, no large arrays
    assert np.array_equal(decisions["max_radius"].to_numpy(), frame["max_radius"].to_numpy(), equal_nan=True)
    small = next(c for c in decisions if c not in frame.columns[:8] and getattr(decisions[c].iloc[0], "ndim", 0) > 0)
    assert decisions[small].iloc[0].shape == frame[small].iloc[0].shape  # a small array comes back in its shape
    import pandas as pd

    stored = pd.read_parquet(first[1])["observed_state"]  # unperturbed: the simulator's own state, not stored twice
    same = [np.array_equal(a, b) for a, b in zip(frame["observed_state"], frame["true_state"])]
    assert stored.isna().tolist() == same and any(same)
    assert all(
        np.array_equal(a, np.asarray(b, dtype=np.float32))
        for a, b in zip(decisions["observed_state"], frame["observed_state"])
    )  # filled back on reading
