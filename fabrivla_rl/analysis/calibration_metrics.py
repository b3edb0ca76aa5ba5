"""The Table-2 metrics of a calibrated box over executed prefixes (env action units)."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

# SciPy and statsmodels are imported where used: together they cost ~1 s at import, which
# every CLI command paid through the demo summary


def wilson_interval(successes: int, trials: int, level: float = 0.95) -> tuple[float, float]:
    from statsmodels.stats.proportion import proportion_confint

    lo, hi = proportion_confint(successes, trials, alpha=1 - level, method="wilson")
    return float(lo), float(hi)


def table2_row(radius: np.ndarray, residual: np.ndarray, global_radius: float) -> dict:
    """Metrics for one method: ``radius`` and ``residual`` are ``(N, H_e, d)``, residual = |A* − Â|."""
    n = radius.shape[0]
    inside = joint_inside(radius, residual)
    max_radius = radius.reshape(n, -1).max(axis=1)
    max_residual = residual.reshape(n, -1).max(axis=1)
    lo, hi = wilson_interval(int(inside.sum()), n)
    if np.ptp(max_radius) > 0 and np.ptp(max_residual) > 0:
        from scipy import stats

        corr = float(stats.pearsonr(max_radius, max_residual).statistic)
    else:
        corr = float("nan")  # a constant radius has no correlation with anything
    return {
        "coverage": float(inside.mean()),
        "coverage_wilson95": [lo, hi],
        "mean_radius": float(radius.mean()),
        "p90_max_radius": float(np.percentile(max_radius, 90)),
        "p95_max_radius": float(np.percentile(max_radius, 95)),
        "pearson_max_radius_vs_max_residual": corr,
        "tighter_than_global_everywhere": float((radius < global_radius).reshape(n, -1).all(axis=1).mean()),
        "global_to_method_mean_radius": float(global_radius / radius.mean()),
    }


def coverage_curve(test_scores: np.ndarray, calibration_scores: np.ndarray, alphas, quantile) -> list[float]:
    """Empirical joint coverage on test scores at each α, with q̂ from ``quantile(cal, α)``.

    NaN at the α for which the calibration set is too small (n < ⌈1/α⌉ − 1: no conformal rank).
    """
    n = len(calibration_scores)

    def defined(a) -> bool:
        return n >= math.ceil(1 / Fraction(str(a))) - 1

    return [
        float((test_scores <= quantile(calibration_scores, a)).mean()) if defined(a) else float("nan") for a in alphas
    ]


def joint_inside(radius: np.ndarray, residual: np.ndarray) -> np.ndarray:
    """Per decision: whether every entry of the residual lies within the radius (the joint box)."""
    n = radius.shape[0]
    return (residual <= radius).reshape(n, -1).all(axis=1)


def coverage_by_group(inside: np.ndarray, groups, target: float) -> dict[str, dict]:
    """Joint coverage per group (e.g. task), with its Wilson interval and whether it holds the target.

    The guarantee is marginal over the calibration distribution: groups may fall below the
    target while the total holds it. ``n``-weighted group coverages sum back to the total.
    """
    inside, groups = np.asarray(inside, dtype=bool), np.asarray(groups)
    out = {}
    for g in dict.fromkeys(groups.tolist()):
        hits = inside[groups == g]
        lo, hi = wilson_interval(int(hits.sum()), len(hits))
        out[str(g)] = {
            "n": int(len(hits)),
            "covered": int(hits.sum()),
            "coverage": float(hits.mean()),
            "wilson95": [lo, hi],
            "target_in_interval": lo <= target <= hi,
            "below_target": hi < target,
        }
    return out
