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
        return {
            "q": np.asarray(q),
            "covered": covered,
            "coverage": float(covered.mean()) if len(covered) else math.nan,
            "running_coverage": np.cumsum(covered) / np.arange(1, len(covered) + 1),
        }

    def bound(self, steps: int) -> float:
        """The deterministic bound on |long-run error rate − α| after ``steps`` updates (α_1 = α)."""
        return (max(self.alpha, 1 - self.alpha) + self.gamma) / (self.gamma * steps)


class QuantileTracker:
    """The radius multiplier tracked directly: q_{t+1} = q_t + η (err_t − α) (quantile tracking,
    Angelopoulos, Candès & Tibshirani 2023, "Conformal PID control").

    A documented variant of ACI for shifts that carry the scores beyond every calibration
    score: ACI's quantile of the calibration scores is then infinite, while q_t here keeps
    growing by η(1−α) per miss, so the set stays finite. For scores in [0, B] and q_1 in
    [0, B] the long-run miscoverage satisfies |(1/T) Σ err_t − α| ≤ (B + η) / (η T); like
    ACI's, a guarantee on the average over the run, not a conditional one.

    Examples:
        >>> g = np.random.default_rng(0)
        >>> tracker = QuantileTracker(q0=1.6, alpha=0.1, lr=0.5)
        >>> out = tracker.run(10 * np.abs(g.normal(size=3000)))  # scores ten times those q0 was set for
        >>> abs(out["coverage"] - 0.9) < 0.02, out["q"][-1] > 10
        (True, True)
    """

    def __init__(self, q0: float, alpha: float = 0.1, lr: float = 0.5):
        if not 0 < alpha < 1 or not lr > 0 or not math.isfinite(q0):
            raise CalibrationError(
                f"quantile tracking needs 0 < alpha < 1, lr > 0 and a finite q0, got alpha={alpha}, lr={lr}, q0={q0}"
            )
        self.q, self.alpha, self.lr = float(q0), float(alpha), float(lr)

    def update(self, score: float) -> bool:
        covered = bool(score <= self.q)
        self.q += self.lr * ((0.0 if covered else 1.0) - self.alpha)
        return covered

    def run(self, scores) -> dict:
        q, covered = [], []
        for s in np.asarray(scores, dtype=np.float64).reshape(-1):
            q.append(self.q)
            covered.append(self.update(float(s)))
        covered = np.asarray(covered)
        return {
            "q": np.asarray(q),
            "covered": covered,
            "coverage": float(covered.mean()) if len(covered) else math.nan,
            "running_coverage": np.cumsum(covered) / np.arange(1, len(covered) + 1),
        }

    def bound(self, steps: int, score_bound: float) -> float:
        """The bound on |long-run error rate − α| after ``steps`` updates, for scores (and q_1) in [0, B]."""
        return (score_bound + self.lr) / (self.lr * steps)
