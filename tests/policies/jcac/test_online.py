"""ACI under a known shift reaches its long-run target (a deterministic bound); the frozen q̂ does not."""

import math

import numpy as np
import pytest
from scipy import stats

from fabrivla_rl.errors import CalibrationError
from fabrivla_rl.policies.jcac.conformal import conformal_quantile
from fabrivla_rl.policies.jcac.online import AdaptiveConformal

ALPHA = 0.1


@pytest.mark.parametrize("scale", [0.5, 2.0, 4.0])  # narrower and wider scores than calibrated
def test_aci_holds_its_long_run_bound_under_shift_and_the_frozen_quantile_does_not(scale):
    g = np.random.default_rng(1)
    calibration = np.abs(g.normal(size=1000))
    stream = scale * np.abs(g.normal(size=4000))
    aci = AdaptiveConformal(calibration, alpha=ALPHA, gamma=0.01)
    out = aci.run(stream)
    # deterministic (any sequence): |long-run error − α| <= (max(α, 1−α) + γ) / (γ T) = 0.0228 here
    assert abs((1 - out["coverage"]) - ALPHA) <= aci.bound(len(stream))
    frozen = conformal_quantile(calibration, ALPHA)
    frozen_coverage = (stream <= frozen).mean()
    expected = 2 * stats.norm.cdf(frozen / scale) - 1  # P(scale |Z| <= q̂)
    assert frozen_coverage == pytest.approx(expected, abs=4 * math.sqrt(expected * (1 - expected) / len(stream)))
    assert abs(frozen_coverage - (1 - ALPHA)) > 0.05  # the frozen set misses the target under this shift


def test_without_shift_aci_stays_near_the_frozen_quantile():
    g = np.random.default_rng(2)
    calibration = np.abs(g.normal(size=2000))
    out = AdaptiveConformal(calibration, ALPHA, gamma=0.005).run(np.abs(g.normal(size=4000)))
    frozen = conformal_quantile(calibration, ALPHA)
    assert abs(np.median(out["q"][1000:]) - frozen) < 0.15 and abs(out["coverage"] - 0.9) < 0.03


def test_extreme_levels_and_bad_inputs():
    aci = AdaptiveConformal([1.0, 2.0, 3.0], alpha=0.5, gamma=1.0)
    aci.alpha_t = 0.0
    assert aci.multiplier() == math.inf  # asks for more than every score: cover everything
    aci.alpha_t = 1.0
    assert aci.multiplier() == 0.0
    with pytest.raises(CalibrationError):
        AdaptiveConformal([], 0.1)
    with pytest.raises(CalibrationError):
        AdaptiveConformal([1.0], 0.1, gamma=0)


@pytest.mark.parametrize("scale", [0.3, 10.0])  # scores far below and far beyond what q0 was set for
def test_quantile_tracking_holds_its_long_run_bound_where_aci_goes_unbounded(scale):
    from fabrivla_rl.policies.jcac.online import QuantileTracker

    g = np.random.default_rng(3)
    calibration = np.abs(g.normal(size=200))
    stream = scale * np.abs(g.normal(size=4000))
    tracker = QuantileTracker(conformal_quantile(calibration, ALPHA), ALPHA, lr=0.2)
    out = tracker.run(stream)
    assert abs((1 - out["coverage"]) - ALPHA) <= tracker.bound(len(stream), max(stream.max(), out["q"][0]))
    assert np.isfinite(out["q"]).all()
    expected = scale * stats.norm.ppf(1 - ALPHA / 2)  # the 90% quantile of scale |Z|
    assert np.median(out["q"][2000:]) == pytest.approx(expected, rel=0.15)  # it tracks the stream's quantile
    if scale > 1:  # ACI asks beyond the largest calibration score: an unbounded set, often
        aci = AdaptiveConformal(calibration, ALPHA, gamma=0.01).run(stream)
        assert np.isinf(aci["q"]).mean() > 0.5
