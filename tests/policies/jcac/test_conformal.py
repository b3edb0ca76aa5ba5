import math
from pathlib import Path

import numpy as np
import pytest
import torch

from fabrivla_rl.errors import CalibrationError, DataError
from fabrivla_rl.policies.jcac import (
    Calibration,
    calibrate,
    conformal_quantile,
    conformal_rank,
    in_joint_box,
    joint_scores,
)


@pytest.mark.parametrize(
    "n, alpha, rank", [(9, 0.1, 9), (19, 0.1, 18), (99, 0.1, 90), (9, 0.7, 3), (4, 0.2, 4), (1, 0.5, 1)]
)
def test_exact_rank_table(n, alpha, rank):
    assert conformal_rank(n, alpha) == rank


def test_quantile_picks_the_ranked_score():
    s = torch.arange(1.0, 10.0)[torch.randperm(9)]
    assert conformal_quantile(s, 0.1) == 9.0  # n = 9: the maximum
    s = torch.arange(1.0, 20.0)[torch.randperm(19)]
    assert conformal_quantile(s, 0.1) == 18.0  # n = 19: the 18th smallest


@pytest.mark.parametrize("bad", [0, 1, 0.0, 1.0, -0.1, 1.5, float("nan"), "x"])
def test_bad_alpha(bad):
    with pytest.raises(CalibrationError, match="alpha"):
        conformal_rank(100, bad)


def test_too_few_samples():
    with pytest.raises(CalibrationError, match="need at least ceil\\(1/alpha\\) - 1 = 9"):
        conformal_rank(8, 0.1)
    with pytest.raises(CalibrationError, match="too few"):
        conformal_quantile(torch.rand(8), 0.1)


def test_matches_numpy_inverted_cdf_away_from_exact_boundaries():
    rng = np.random.default_rng(0)
    checked = 0
    while checked < 300:
        n = int(rng.integers(1, 400))
        alpha = float(np.round(rng.uniform(0.005, 0.995), int(rng.integers(1, 5))))
        if not 0 < alpha < 1 or n < math.ceil(1 / alpha) - 1:
            continue
        if abs((n + 1) * (1 - alpha) - round((n + 1) * (1 - alpha))) < 1e-9:
            continue  # numpy's float arithmetic disagrees with exact ranks exactly at integers
        s = rng.standard_t(3, n)
        ref = np.quantile(np.r_[s, np.inf], 1 - alpha, method="inverted_cdf")
        assert conformal_quantile(s, alpha) == ref, (n, alpha)
        checked += 1


def test_exact_boundary_uses_exact_arithmetic():
    # (n+1)(1-alpha) = 10 * 0.3 = 3 exactly; in floats 1 - 0.7 = 0.30000000000000004 -> rank 4
    assert math.ceil(10 * (1 - 0.7)) == 4
    assert conformal_rank(9, 0.7) == 3


def _synthetic(n, rng):
    x = rng.uniform(-1, 1, (n, 5, 4))
    scale = 0.05 + 0.5 * np.abs(x)  # heteroscedastic
    resid = scale * rng.standard_t(2.5, (n, 5, 4))  # heavy-tailed
    prefix = x
    return torch.tensor(prefix + resid), torch.tensor(prefix), torch.tensor(scale)


def test_score_inside_iff_every_element_inside_and_invariances():
    rng = np.random.default_rng(1)
    ref, pre, sigma = _synthetic(500, rng)
    q = conformal_quantile(joint_scores(ref, pre, sigma), 0.1)
    inside, score = in_joint_box(ref, pre, sigma, q)
    elementwise = ((ref - pre).abs() / sigma <= q).flatten(1).all(1)
    assert torch.equal(inside, elementwise)
    # the radius form agrees except for ties within one rounding step of the boundary
    radius_form = ((ref - pre).abs() <= q * sigma * (1 + 1e-12)).flatten(1).all(1)
    assert torch.equal(inside, radius_form)
    assert 0 < inside.float().mean() < 1
    perm = torch.randperm(500)
    assert conformal_quantile(score[perm], 0.1) == q
    c = 3.7
    assert conformal_quantile(joint_scores(c * ref, c * pre, c * sigma), 0.1) == pytest.approx(q, rel=1e-12)


@pytest.mark.parametrize("wrong_sigma", [False, True])
def test_monte_carlo_validity(wrong_sigma):
    """Mean joint coverage over R independent calibration/test draws.

    Theory (exchangeable, continuous scores): E[coverage] lies in [1-α, 1-α+1/(n+1)]. The
    Monte-Carlo error of the mean of R per-draw coverages is bounded with 4 empirical
    standard errors (a false alarm probability below 1e-4 per side).
    """
    rng = np.random.default_rng(2 + wrong_sigma)
    n, m, R, alpha = 99, 100, 1500, 0.1
    cover = np.empty(R)
    for r in range(R):
        ref, pre, sigma = _synthetic(n + m, rng)
        if wrong_sigma:
            sigma = torch.ones_like(sigma) + torch.tensor(rng.uniform(0, 2, sigma.shape))  # unrelated to the noise
        scores = joint_scores(ref, pre, sigma)
        q = conformal_quantile(scores[:n], alpha)
        cover[r] = (scores[n:] <= q).double().mean().item()
    se = cover.std(ddof=1) / math.sqrt(R)
    assert 1 - alpha - 4 * se <= cover.mean() <= 1 - alpha + 1 / (n + 1) + 4 * se, (cover.mean(), se)


def test_wrong_sigma_only_changes_width():
    rng = np.random.default_rng(5)
    ref, pre, sigma = _synthetic(2000, rng)
    right = conformal_quantile(joint_scores(ref, pre, sigma), 0.1) * sigma.mean()
    ones = torch.ones_like(sigma)
    wrong = conformal_quantile(joint_scores(ref, pre, ones), 0.1) * ones.mean()
    assert wrong > right  # a σ that ignores the noise level gives wider boxes, not invalid ones


def test_bad_inputs_and_artifact_round_trip(tmp_path):
    ref, pre, sigma = _synthetic(50, np.random.default_rng(3))
    bad = ref.clone()
    bad[0, 0, 0] = float("nan")
    with pytest.raises(CalibrationError, match="NaN"):
        joint_scores(bad, pre, sigma)
    with pytest.raises(CalibrationError, match="positive"):
        joint_scores(ref, pre, torch.zeros_like(sigma))
    with pytest.raises(CalibrationError, match="shape"):
        joint_scores(ref, pre[:, :3], sigma)
    with pytest.raises(CalibrationError, match="NaN"):
        conformal_quantile(torch.tensor([1.0, float("inf")] * 10), 0.1)
    scores = joint_scores(ref, pre, sigma)
    ids = [f"cal-{i}" for i in range(50)]
    with pytest.raises(CalibrationError, match="both the fit and the calibration"):
        calibrate(scores, 0.1, calibration_ids=ids, fit_ids=["cal-3", "fit-1"])
    with pytest.raises(CalibrationError, match="calibration and the test"):
        calibrate(scores, 0.1, calibration_ids=ids, test_ids=["cal-7"])
    art = calibrate(scores, 0.1, calibration_ids=ids, fit_ids=["fit-1"], sigma_min=1e-3, head="head.safetensors")
    art.save(tmp_path / "cal.json")
    assert Calibration.load(tmp_path / "cal.json") == art
    assert art.q_hat == conformal_quantile(scores, 0.1) and art.alpha == "0.1" and art.n == 50
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(DataError):
        Calibration.load(tmp_path / "bad.json")


def test_an_artifact_names_its_head_relative_to_itself_so_its_bytes_do_not_name_the_run_directory(tmp_path):
    """A study locks the artifact's digest: two runs in two directories must write the same bytes."""
    written = []
    for run in ("run-a", "run-b"):
        head = tmp_path / run / "jcac" / "heads" / "transformer"
        head.mkdir(parents=True)
        art = calibrate(torch.arange(1.0, 20.0), 0.1, calibration_ids=range(19), head=str(head))  # absolute, as fitted
        art.save(tmp_path / run / "jcac" / "calibration.json")
        written.append((tmp_path / run / "jcac" / "calibration.json").read_bytes())
    assert written[0] == written[1] and b"run-a" not in written[0]
    moved = tmp_path / "moved"
    (tmp_path / "run-a").rename(moved)  # the whole run moves: the artifact still finds its head
    loaded = Calibration.load(moved / "jcac" / "calibration.json")
    assert Path(loaded.head).resolve() == (moved / "jcac" / "heads" / "transformer").resolve()
