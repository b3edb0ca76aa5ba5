"""On-policy JCAC on the toy suite: one seeded decision per episode, disjoint splits, valid held-out coverage.

The toy policy is the scripted expert plus seeded noise; its references come from simulator
cloning at the drawn decision. Statistical validity is checked against the exact law of split
conformal: with n calibration and m test scores exchangeable and continuous, the number of
covered test scores is Beta-Binomial(m, k, n + 1 − k), k = ⌈(n + 1)(1 − α)⌉.
"""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.stats import betabinom

from fabrivla_rl.collectors import CollectConfig, build_plan, collect
from fabrivla_rl.data import RunBuffer, RunPlan
from fabrivla_rl.envs import get_suite
from fabrivla_rl.envs.cloning import drawn_decision
from fabrivla_rl.errors import CalibrationError, ConfigurationError
from fabrivla_rl.policies import NoisyExpertPolicy
from fabrivla_rl.policies.jcac.conformal import ON_POLICY, Calibration, conformal_rank
from fabrivla_rl.policies.jcac.on_policy import calibrate_on_policy, drawn_mask, drawn_rows
from tests.toy_suite import REFERENCE

WINDOW = 6
SPLITS = ("train", "dev", "scale_fit", "calibration", "test", "eval")  # all 40 fixed layouts per task


def _with_unit_sigma(table):
    """A global-radius JCAC (σ = 1): the score of a decision is its largest |A* − Â| over the executed steps."""
    from fabrivla_rl.policies.jcac.conformal import executed_scores

    sigma = torch.ones_like(table["prefix"])
    table["sigma"] = sigma
    table["score"] = executed_scores(table["reference"], table["prefix"].float(), sigma, table["executed_steps"])
    return table


@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    """Every toy layout x 5 noise rollouts, each stopped at its drawn decision."""
    out = tmp_path_factory.mktemp("onpolicy") / "run"
    sizes = (10, 4, 10, 8, 4, 4)  # the toy suite's split sizes
    items = [it for s, n in zip(SPLITS, sizes) for it in build_plan(REFERENCE, "all", n, splits=(s,), rollouts=5)]
    plan = RunPlan([replace(it, item=i) for i, it in enumerate(items)])
    config = CollectConfig(image_size=16, thumbnail_size=0, drawn_window=WINDOW, stop_at_drawn=True)
    collect(plan, out, NoisyExpertPolicy(REFERENCE, 4, noise_std=0.3), config, progress=False)
    return RunBuffer(out)


def test_each_episode_has_one_reference_at_its_drawn_decision_and_stops_there(pool):
    suite = get_suite(REFERENCE)
    table = pool.decisions()
    referenced = torch.isfinite(table["reference"]).all(-1).any(-1)
    rows = pool.episode_rows()
    assert len(rows) == 400
    stopped = ended_before = 0
    for row in rows:
        d = drawn_decision(row.seed, suite.tasks.index(row.task), WINDOW)
        m = table["item"] == row.item
        decisions = table["decision"][m]
        if row.decisions > d:  # running at D: D is its last decision and the only one with a reference
            stopped += 1
            assert int(decisions.max()) == d and row.decisions == d + 1
            assert referenced[m].tolist() == [i == d for i in decisions.tolist()]
        else:  # it ended (a success) before D: it contributes no decision to the population
            ended_before += 1
            assert row.success and not referenced[m].any()
    assert stopped > 200 and ended_before > 0  # both cases occur at this window
    assert int(drawn_mask(_with_unit_sigma(table), WINDOW).sum()) == stopped
    # the draw is uniform on the window: a chi-square test over the 80 layouts' draws
    draws = np.array([drawn_decision(s, t, WINDOW) for t in range(2) for s in range(40)])
    counts = np.bincount(draws, minlength=WINDOW)
    chi2 = float(((counts - len(draws) / WINDOW) ** 2 / (len(draws) / WINDOW)).sum())
    from scipy.stats import chi2 as chi2_law

    assert chi2_law.sf(chi2, WINDOW - 1) > 1e-3


def test_held_out_coverage_follows_the_split_conformal_law(pool):
    """Random disjoint calibration / test halves of the pool: the covered count is Beta-Binomial."""
    suite = get_suite(REFERENCE)
    rows = drawn_rows(_with_unit_sigma(pool.decisions()), WINDOW)
    assert torch.isfinite(rows["score"]).all() and len(torch.unique(rows["score"])) == len(rows)  # continuous
    episodes = rows["item"].unique()
    perm = torch.randperm(len(episodes), generator=torch.Generator().manual_seed(0))
    cal_items = set(episodes[perm[: len(episodes) // 2]].tolist())
    is_cal = torch.tensor([i in cal_items for i in rows["item"].tolist()])
    cal, test = rows[is_cal], rows[~is_cal]
    # one layout with several rollouts is several episodes; ids carry the item to keep them apart
    artifact = calibrate_on_policy(
        _by_item(cal),
        0.1,
        tasks=suite.tasks,
        condition="nominal",
        window=WINDOW,
        head="global",
        policy_fingerprint="expert+noise",
    )
    assert artifact.distribution == ON_POLICY and "U{0..5}" in artifact.decision_law
    n, m = len(cal), len(test)
    k = conformal_rank(n, 0.1)
    covered = int((test["score"].double() <= artifact.q_hat).sum())
    law = betabinom(m, k, n + 1 - k)
    assert law.cdf(covered) > 5e-4 and law.sf(covered - 1) > 5e-4, (covered, m, law.mean())
    # the per-task references of the comparable risk: one sorted entry per calibration decision
    assert sum(len(v) for v in artifact.task_max_sigma.values()) == n


def _by_item(rows):
    """Rows whose ``seed`` is made unique per episode (layout x rollout), as the ids of the splits."""
    rows = rows.clone()
    rows["seed"] = rows["item"]
    return rows


def test_calibration_refuses_test_episodes_it_was_calibrated_on(pool):
    rows = _by_item(drawn_rows(_with_unit_sigma(pool.decisions()), WINDOW))
    half = rows[: len(rows) // 2]
    with pytest.raises(CalibrationError, match="both the calibration and the test split"):
        calibrate_on_policy(
            half,
            0.1,
            tasks=get_suite(REFERENCE).tasks,
            condition="nominal",
            window=WINDOW,
            head="global",
            policy_fingerprint=None,
            test_rows=half[:3],
        )


def test_the_artifact_says_where_it_holds_and_ranks_per_task(tmp_path):
    sigmas = {"reach-left": [0.1, 0.2, 0.3], "reach-right": [1.0, 2.0, 3.0]}
    art = Calibration(
        "0.1",
        9,
        2.0,
        0.0,
        "heads/global",
        "abc",
        distribution=ON_POLICY,
        condition="delay@1",
        decision_law="D ~ U{0..9}",
        task_max_sigma=sigmas,
    )
    art.save(tmp_path / "a.json")
    back = Calibration.load(tmp_path / "a.json")
    assert back == art and back.label() == "on-policy states under delay@1; D ~ U{0..9}"
    # the same rank in either task, whatever the task's scale
    assert back.risk("reach-left", 0.25) == back.risk("reach-right", 2.5) == 0.5
    assert back.risk("reach-left", 5.0) == 0.75 and back.risk("reach-left", 0.0) == 0.0
    assert math.isnan(back.risk("unknown", 1.0))
    assert back.typical_radius("reach-right") == pytest.approx(4.0)


def test_stopping_needs_a_window():
    with pytest.raises(ConfigurationError, match="drawn decision window"):
        CollectConfig(stop_at_drawn=True)
    with pytest.raises(ConfigurationError, match="window must be >= 1"):
        drawn_decision(1, 0, 0)
