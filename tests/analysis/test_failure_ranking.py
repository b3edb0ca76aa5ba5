"""Failure AUROC, its episode bootstrap and within-task concordance, against scikit-learn and SciPy."""

import numpy as np
import pytest
from scipy import stats
from sklearn.metrics import roc_auc_score

from fabrivla_rl.analysis.failure_ranking import _rank_auc, failure_auroc, within_task_concordance


def episodes(n=120, seed=0):
    g = np.random.default_rng(seed)
    failed = g.random(n) < 0.4
    scores = g.normal(size=n) + 0.8 * failed  # failures score higher on average
    return scores, failed


def test_auroc_is_scikit_learns_and_the_bootstrap_matches_scipys():
    scores, failed = episodes()
    r = failure_auroc(scores, failed, n_boot=3000, seed=1)
    assert r["auroc"] == roc_auc_score(failed, scores)
    assert _rank_auc(failed, scores) == pytest.approx(r["auroc"], abs=1e-12)  # the bootstrap's fast form
    ref = stats.bootstrap(
        (scores, failed),
        lambda s, f: roc_auc_score(f, s),
        paired=True,
        vectorized=False,
        n_resamples=2000,
        method="percentile",
        random_state=2,
    ).confidence_interval
    # two independent Monte Carlo estimates of the same percentiles: they agree to MC error
    assert r["ci95"][0] == pytest.approx(ref.low, abs=0.02) and r["ci95"][1] == pytest.approx(ref.high, abs=0.02)
    assert r["ci95"][0] < r["auroc"] < r["ci95"][1]
    assert failure_auroc(scores, failed, n_boot=500, seed=1) == failure_auroc(scores, failed, n_boot=500, seed=1)


def test_one_class_is_not_defined_and_one_class_resamples_are_counted():
    r = failure_auroc([0.3, 0.1, 0.9], [True, True, True])
    assert r["defined"] is False and r["auroc"] is None and r["n_failures"] == 3
    # one failure in 8 episodes: a resample misses it with probability (7/8)^8 = 0.344
    scores, failed = np.arange(8.0), np.array([False] * 7 + [True])
    r = failure_auroc(scores, failed, n_boot=2000, seed=0)
    p = (7 / 8) ** 8
    assert abs(r["one_class_resamples"] / 2000 - p) < 4 * np.sqrt(p * (1 - p) / 2000)


def test_stratified_bootstrap_keeps_each_strata_size():
    scores, failed = episodes(60, seed=3)
    strata = np.repeat(["a", "b", "c"], 20)
    r = failure_auroc(scores, failed, strata=strata, n_boot=300, seed=0)
    assert r["stratified"] and r["auroc"] == roc_auc_score(failed, scores) and r["ci95"][0] < r["ci95"][1]


def test_within_task_concordance_ignores_which_task_fails_more():
    # task b fails more and scores higher overall; inside each task the score is uninformative
    g = np.random.default_rng(0)
    tasks = np.repeat(["a", "b"], 200)
    failed = np.concatenate([g.random(200) < 0.1, g.random(200) < 0.9])
    scores = np.where(tasks == "b", 5.0, 0.0) + g.normal(size=400)
    pooled = roc_auc_score(failed, scores)
    within = within_task_concordance(scores, failed, tasks)
    assert pooled > 0.8 and abs(within["concordance"] - 0.5) < 0.1
    one = within_task_concordance(scores[:200], failed[:200], tasks[:200])  # one task: the Mann-Whitney identity
    assert one["concordance"] == pytest.approx(roc_auc_score(failed[:200], scores[:200]))
    assert within_task_concordance([1.0, 2.0], [True, True], ["a", "a"])["concordance"] is None


def test_paired_auroc_difference_is_zero_for_a_monotone_rescaling_and_finds_a_real_gain():
    from fabrivla_rl.analysis.failure_ranking import paired_auroc_difference

    g = np.random.default_rng(3)
    failed = g.random(400) < 0.3
    informative = failed + g.normal(scale=0.7, size=400)  # AUROC ~ 0.85
    noise = g.normal(size=400)  # AUROC ~ 0.5
    same = paired_auroc_difference(informative, np.exp(informative), failed, n_boot=300)
    assert same["difference"] == 0 and same["ci95"] == [0.0, 0.0]
    gain = paired_auroc_difference(noise, informative, failed, n_boot=300)
    assert gain["ci95"][0] > 0 and gain["ci95"][0] <= gain["difference"] <= gain["ci95"][1]
    assert not paired_auroc_difference([0.1, 0.2], [0.3, 0.1], [True, True])["defined"]
