"""Closed loop with expert references (cloning) and radius-triggered replanning, through the collector."""

import math

import pytest
import torch
from tensordict import TensorDict

from fabrivla_rl.collectors import build_plan
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.policies.jcac.conformal import executed_scores
from fabrivla_rl.policies.replanning import RadiusTriggeredReplanning
from tests.collectors.test_closed_loop import assert_same_buffers, run

PLAN = build_plan("mt50", ["reach-v3", "pick-place-v3"], 1, conditions=["nominal", "delay@1"])  # lean + general path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("replan")
    return {
        "fixed": run(root, "fixed", plan=PLAN, workers=1),
        "references": run(root, "references", plan=PLAN, workers=1, reference_fraction=1.0),
    }


def test_references_leave_the_run_unchanged_and_score_the_executed_prefix(runs):
    fixed, cloned = runs["fixed"].decisions(), runs["references"].decisions()
    assert [r.success for r in runs["fixed"].episode_rows()] == [r.success for r in runs["references"].episode_rows()]
    for key in fixed.keys(True, True):
        if key not in ("reference", "score", "latency_s"):
            assert torch.equal(fixed.get(key), cloned.get(key)) or torch.allclose(
                fixed.get(key), cloned.get(key), rtol=0, atol=0, equal_nan=True
            ), key
    assert fixed["score"].isnan().all() and torch.isfinite(cloned["score"]).all()
    again = executed_scores(cloned["reference"], cloned["prefix"], cloned["sigma"], cloned["executed_steps"])
    assert torch.equal(again, cloned["score"])
    full = ((cloned["reference"] - cloned["prefix"]).abs() / cloned["sigma"]).flatten(1).amax(1)
    whole = (cloned["executed_steps"] == 5) & torch.isfinite(cloned["reference"]).all(-1).all(-1)
    assert torch.equal(cloned["score"][whole], full[whole])  # a whole prefix scores all of it


def test_an_infinite_threshold_reproduces_fixed_h5_exactly(runs, tmp_path):
    assert_same_buffers(runs["fixed"], run(tmp_path, "inf", plan=PLAN, workers=1, replan_threshold=math.inf))


def test_a_finite_threshold_runs_one_step_where_the_radius_exceeds_it(runs, tmp_path):
    radii = runs["fixed"].decisions()["max_radius"]
    threshold = float(radii.median())
    table = run(tmp_path, "short", plan=PLAN, workers=1, replan_threshold=threshold, reference_fraction=1.0).decisions()
    over = table["max_radius"] > threshold
    steps = table["executed_steps"]
    ended = torch.zeros_like(over)  # the last decision of an episode may stop early
    ended[torch.cat([table["item"][1:] != table["item"][:-1], torch.tensor([True])])] = True
    assert over.any() and (~over).any()
    assert (steps[over] == 1).all()
    assert (steps[~over & ~ended] == 5).all() and (steps[~over] <= 5).all()
    assert (table["executed"][over][:, 1:] == 0).all()  # the rest of an uncertain prefix did not run
    assert len(table) > len(radii)  # shorter prefixes: more decisions for the same plan
    assert torch.isfinite(table["score"]).all()


def test_the_rule_and_its_settings_are_checked():
    rule = RadiusTriggeredReplanning(0.5, n_exec=5, short_steps=2)
    td = TensorDict({("jcac", "max_radius"): torch.tensor([0.5, 0.51])}, batch_size=[2])
    assert rule(td)["prefix_length"].tolist() == [5, 2]
    with pytest.raises(ConfigurationError, match="1..4"):
        RadiusTriggeredReplanning(0.5, n_exec=5, short_steps=5)
    with pytest.raises(ConfigurationError, match="needs JCAC"):
        rule(TensorDict({}, batch_size=[2]))
    with pytest.raises(ConfigurationError, match="threshold"):
        RadiusTriggeredReplanning(float("nan"), n_exec=5)
