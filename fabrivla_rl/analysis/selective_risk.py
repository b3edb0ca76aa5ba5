"""The retrospective selective-risk curve: failure risk of the episodes retained from low to high score.

Episodes are retained in increasing order of a score (the max JCAC radius over the first
five decisions, say); at each retained fraction the curve gives the observed failure rate
of what is retained. Episodes with tied scores cannot be separated by the score, so they
enter together: the curve has a point only where a tie group ends. The retained fraction
1.0 is the no-deferral prevalence. Nothing is deferred: the curve measures ranking only.
"""

from __future__ import annotations

import numpy as np


def selective_risk(scores, failed) -> tuple[np.ndarray, np.ndarray]:
    """``(retained_fraction, risk)`` at the end of every tie group, lowest scores first.

    Examples:
        >>> selective_risk([0.1, 0.5, 0.5, 0.9], [False, False, True, True])
        (array([0.25, 0.75, 1.  ]), array([0.        , 0.33333333, 0.5       ]))
    """
    scores, failed = np.asarray(scores, dtype=np.float64), np.asarray(failed, dtype=bool)
    if scores.shape != failed.shape or scores.ndim != 1 or not len(scores):
        raise ValueError("selective risk needs one score and one outcome per episode")
    order = np.argsort(scores, kind="stable")
    s, f = scores[order], failed[order]
    ends = np.flatnonzero(np.r_[s[1:] != s[:-1], True])  # the last index of every tie group
    retained = ends + 1
    return retained / len(s), np.cumsum(f)[ends] / retained


def risk_at(fractions, scores, failed) -> np.ndarray:
    """The curve read at ``fractions`` (step function: the first tie-group end at or beyond each)."""
    retained, risk = selective_risk(scores, failed)
    index = np.searchsorted(retained, np.asarray(fractions, dtype=np.float64) - 1e-12)
    return risk[np.minimum(index, len(risk) - 1)]


def area_under_risk(scores, failed) -> float:
    """The area under the risk–retained-fraction step curve (lower: failures ranked later)."""
    retained, risk = selective_risk(scores, failed)
    widths = np.diff(np.r_[0.0, retained])
    return float(np.sum(widths * risk))


def selective_risk_curve(
    scores, failed, *, n_boot: int = 2000, seed: int = 0, level: float = 0.95, grid: int = 20
) -> dict:
    """The curve, its percentile episode-bootstrap band on a grid of retained fractions, the prevalence.

    Returns ``fractions`` (the grid, 1/grid .. 1), ``risk`` (the observed curve there),
    ``low``/``high`` (the band), ``prevalence``, ``half_retained_risk`` (at 0.5), ``area``,
    and the tie-grouped curve itself (``curve_fraction``, ``curve_risk``).
    """
    scores, failed = np.asarray(scores, dtype=np.float64), np.asarray(failed, dtype=bool)
    fractions = np.arange(1, grid + 1) / grid
    rng = np.random.default_rng(seed)
    boot = np.empty((n_boot, grid))
    for b in range(n_boot):
        idx = rng.integers(0, len(scores), len(scores))
        boot[b] = risk_at(fractions, scores[idx], failed[idx])
    tail = (1 - level) / 2
    retained, risk = selective_risk(scores, failed)
    return {
        "fractions": fractions.tolist(),
        "risk": risk_at(fractions, scores, failed).tolist(),
        "low": np.quantile(boot, tail, axis=0).tolist(),
        "high": np.quantile(boot, 1 - tail, axis=0).tolist(),
        "prevalence": float(failed.mean()),
        "half_retained_risk": float(risk_at([0.5], scores, failed)[0]),
        "area": area_under_risk(scores, failed),
        "curve_fraction": retained.tolist(),
        "curve_risk": risk.tolist(),
        "n": int(len(scores)),
        "n_boot": n_boot,
        "level": level,
        "seed": seed,
    }


__all__ = ["area_under_risk", "risk_at", "selective_risk", "selective_risk_curve"]
