"""Online conformal calibration under shift: adaptive conformal inference (Gibbs & Candès, 2021).

The frozen split-conformal q̂ covers exchangeable decisions with probability ≥ 1 − α; under a
distribution shift (a perturbation, a policy's own states) it may not. ACI instead updates the
miscoverage level it asks of the calibration scores from the stream of scores it sees:

    α_{t+1} = α_t + γ (α − err_t),   err_t = 1[S_t > q_t],   q_t = Quantile_{1−α_t}(calibration scores)

(q_t = ∞ when α_t ≤ 0, 0 when α_t ≥ 1). Whatever the sequence of scores, the long-run error
rate satisfies |(1/T) Σ_t err_t − α| ≤ (max(α_1, 1 − α_1) + γ) / (γ T): a guarantee on the
*average* over the run, not conditional on a decision, a task or a time window.
"""

from __future__ import annotations

import math

import numpy as np

from fabrivla_rl.errors import CalibrationError


class AdaptiveConformal:
    """The radius multiplier q_t of a calibrated scale head, adapted along one run.

    Examples:
        >>> g = np.random.default_rng(0)
        >>> aci = AdaptiveConformal(np.abs(g.normal(size=1000)), alpha=0.1, gamma=0.01)
        >>> out = aci.run(2 * np.abs(g.normal(size=3000)))  # scores twice as large as calibrated
        >>> abs(out["coverage"] - 0.9) <= aci.bound(3000)
        True
    """

    def __init__(self, calibration_scores, alpha: float = 0.1, gamma: float = 0.005):
        scores = np.sort(np.asarray(calibration_scores, dtype=np.float64).reshape(-1))
        if len(scores) == 0 or not np.isfinite(scores).all():
            raise CalibrationError("ACI needs a non-empty set of finite calibration scores")
        if not 0 < alpha < 1 or not gamma > 0:
            raise CalibrationError(f"ACI needs 0 < alpha < 1 and gamma > 0, got alpha={alpha}, gamma={gamma}")
        self.scores, self.alpha, self.gamma = scores, float(alpha), float(gamma)
        self.alpha_t = float(alpha)

    def multiplier(self) -> float:
        """q_t: the ⌈(n+1)(1−α_t)⌉-th smallest calibration score (∞ past the largest, 0 below the first)."""
        if self.alpha_t <= 0:
            return math.inf
        if self.alpha_t >= 1:
            return 0.0
        rank = math.ceil((len(self.scores) + 1) * (1 - self.alpha_t))
        return math.inf if rank > len(self.scores) else float(self.scores[rank - 1])

    def update(self, score: float) -> bool:
        """Score one decision with the current q_t, then adapt; return whether it was covered."""
        covered = bool(score <= self.multiplier())
        self.alpha_t += self.gamma * (self.alpha - (0.0 if covered else 1.0))
        return covered

    def run(self, scores) -> dict:
        """Feed a stream of joint scores; return q_t, coverage per step and the long-run coverage."""
        q, covered = [], []
        for s in np.asarray(scores, dtype=np.float64).reshape(-1):
            q.append(self.multiplier())
            covered.append(self.update(float(s)))
        covered = np.asarray(covered)
        return {"q": np.asarray(q), "covered": covered, "coverage": float(covered.mean()) if len(covered) else math.nan,
                "running_coverage": np.cumsum(covered) / np.arange(1, len(covered) + 1)}  # fmt: skip

    def bound(self, steps: int) -> float:
        """The deterministic bound on |long-run error rate − α| after ``steps`` updates (α_1 = α)."""
        return (max(self.alpha, 1 - self.alpha) + self.gamma) / (self.gamma * steps)
