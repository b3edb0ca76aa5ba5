"""Paired comparisons of two variants measured on the same units (samples, episodes).

Pairing removes the between-unit variance: the ablation study trains every variant with
the same seeds on the same data and evaluates them on the same held-out samples and the
same closed-loop layouts and noise seeds, so the per-unit differences carry the effect.
"""

from __future__ import annotations

import numpy as np


def paired_difference(a, b, *, weights=None, n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> dict:
    """Mean of ``b - a`` over paired units with a paired percentile-bootstrap CI (SciPy).

    ``weights``: per-unit weights of a weighted mean (e.g. the valid elements of a held-out
    sample, so the difference is that of two element-level means); units are resampled with them.

    Examples:
        >>> round(paired_difference([0.1, 0.2, 0.3], [0.2, 0.2, 0.5])["mean"], 3)
        0.1
    """
    from scipy.stats import bootstrap

    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired values need two 1-d arrays of one length, got {a.shape} and {b.shape}")
    diff = b - a
    w = np.ones_like(diff) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != diff.shape or (w < 0).any() or (len(w) and w.sum() <= 0):
        raise ValueError("weights must be non-negative, one per pair, not all zero")

    def weighted_mean(d, w, axis=-1):
        return (d * w).sum(axis) / w.sum(axis)

    out = {"mean": float(weighted_mean(diff, w)) if len(diff) else None, "n": int(len(diff)), "ci95": None}
    if len(diff) >= 2 and np.ptp(diff) > 0:
        res = bootstrap(
            (diff, w),
            weighted_mean,
            paired=True,
            vectorized=True,
            n_resamples=n_boot,
            confidence_level=level,
            method="percentile",
            random_state=np.random.default_rng(seed),
        )
        out["ci95"] = [float(res.confidence_interval.low), float(res.confidence_interval.high)]
    elif len(diff) >= 2:
        out["ci95"] = [float(diff[0]), float(diff[0])]  # every pair differs by the same amount
    return out


def paired_outcomes(a, b, *, n_boot: int = 2000, seed: int = 0) -> dict:
    """Success of ``b`` minus success of ``a`` on paired episodes: bootstrap CI and McNemar's exact test."""
    from statsmodels.stats.contingency_tables import mcnemar

    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    out = paired_difference(a.astype(float), b.astype(float), n_boot=n_boot, seed=seed)
    table = [[int((a & b).sum()), int((a & ~b).sum())], [int((~a & b).sum()), int((~a & ~b).sum())]]
    out["discordant"] = {"only_a": table[0][1], "only_b": table[1][0]}
    out["mcnemar_p"] = float(mcnemar(table, exact=True).pvalue) if table[0][1] + table[1][0] else 1.0
    return out


def paired_success(fixed, other, key=("task", "seed", "condition")) -> dict:
    """Episodes of two rules on the same units (pandas frames with ``key`` and ``success``): who
    succeeded where the other did not, with a two-sided sign test on the discordant pairs."""
    from scipy.stats import binomtest

    key = list(key)
    joined = fixed[key + ["success"]].merge(other[key + ["success"]], on=key, suffixes=("_fixed", "_rule"))
    a, b = joined["success_fixed"].astype(bool), joined["success_rule"].astype(bool)
    gained, lost = int((~a & b).sum()), int((a & ~b).sum())
    p = binomtest(gained, gained + lost).pvalue if gained + lost else 1.0
    return {"pairs": int(len(joined)), "gained": gained, "lost": lost, "sign_test_p": float(p)}
