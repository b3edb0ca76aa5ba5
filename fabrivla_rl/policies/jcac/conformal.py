"""Split conformal calibration of one joint score per decision.

S_i = max_{h<=H_e, j<=d} |A*_ihj − Â_ihj| / σ_ihj, and q̂ is the ⌈(n+1)(1−α)⌉-th smallest
score. The rank is computed in exact rational arithmetic with α read as the decimal the
user wrote (0.1 is 1/10, not the nearest binary float), so float error can never move it.
Under exchangeability the box {A : |A − Â| <= q̂ σ elementwise} covers all H_e × d entries
jointly with probability at least 1 − α (and at most 1 − α + 1/(n+1) for continuous scores).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Iterable
from dataclasses import asdict, dataclass, replace
from fractions import Fraction
from pathlib import Path

import numpy as np
import torch

from fabrivla_rl.errors import CalibrationError, DataError

ARTIFACT_VERSION = 2


def exact_alpha(alpha) -> Fraction:
    """α as an exact fraction of the decimal it was written as (0.1 -> 1/10)."""
    try:
        value = Fraction(str(alpha)) if isinstance(alpha, float) else Fraction(alpha)
    except (ValueError, TypeError, ZeroDivisionError) as err:
        raise CalibrationError(f"alpha must be a number in (0, 1), got {alpha!r}") from err
    if not 0 < value < 1:
        raise CalibrationError(f"alpha must lie strictly between 0 and 1, got {alpha}")
    return value


def min_calibration_size(alpha) -> int:
    """⌈1/α⌉ − 1: the smallest n for which the conformal rank exists."""
    return math.ceil(1 / exact_alpha(alpha)) - 1


def conformal_rank(n: int, alpha) -> int:
    """The 1-based rank ⌈(n+1)(1−α)⌉ of q̂ among n sorted scores."""
    a = exact_alpha(alpha)
    need = min_calibration_size(alpha)
    if n < need:
        raise CalibrationError(
            f"{n} calibration samples are too few for alpha={alpha}: need at least ceil(1/alpha) - 1 = {need}"
        )
    rank = math.ceil((n + 1) * (1 - a))
    assert 1 <= rank <= n
    return rank


def _finite(name: str, x: torch.Tensor) -> None:
    if not torch.isfinite(x).all():
        raise CalibrationError(f"{name} contains NaN or infinite values")


def joint_scores(reference: torch.Tensor, prefix: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """One score per decision: max over steps and dims of |A* − Â| / σ; inputs ``(N, H_e, d)``."""
    if not (reference.shape == prefix.shape == sigma.shape) or reference.ndim < 2:
        raise CalibrationError(
            f"reference, prefix and sigma must share one (N, H_e, d) shape, got "
            f"{tuple(reference.shape)}, {tuple(prefix.shape)}, {tuple(sigma.shape)}"
        )
    for name, x in (("reference prefix", reference), ("executed prefix", prefix), ("sigma", sigma)):
        _finite(name, x)
    if (sigma <= 0).any():
        raise CalibrationError("sigma must be positive everywhere")
    return ((reference - prefix).abs() / sigma).flatten(1).max(dim=1).values


def executed_scores(
    reference: torch.Tensor, prefix: torch.Tensor, sigma: torch.Tensor, steps: torch.Tensor
) -> torch.Tensor:
    """Joint scores of closed-loop decisions over the steps that ran: max over h < steps and d.

    Rows of ``reference`` that are NaN (no reference, or the expert's look-ahead ended the
    episode) do not count; a decision with no step left to score, or without σ, gets NaN.
    A prefix cut short (replanning, the episode's end) is scored on its executed steps only.
    """
    n, h_e, _ = prefix.shape
    valid = (torch.arange(h_e)[None, :] < steps.reshape(n, 1)) & torch.isfinite(reference).all(-1)
    ratio = ((reference - prefix).abs() / sigma).amax(-1)
    ratio = torch.where(valid, ratio, torch.full_like(ratio, -torch.inf)).amax(-1)
    ok = valid.any(-1) & torch.isfinite(ratio)
    return torch.where(ok, ratio, torch.full_like(ratio, float("nan")))


def conformal_quantile(scores: torch.Tensor | np.ndarray, alpha) -> float:
    """q̂: the ⌈(n+1)(1−α)⌉-th smallest of the calibration scores."""
    s = torch.as_tensor(scores, dtype=torch.float64).flatten()
    _finite("calibration scores", s)
    rank = conformal_rank(s.numel(), alpha)
    return float(torch.sort(s).values[rank - 1])


def in_joint_box(reference, prefix, sigma, q_hat: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(inside, score)`` per decision: inside iff every element satisfies |A − Â| <= q̂ σ."""
    score = joint_scores(reference, prefix, sigma)
    return score <= q_hat, score


def fingerprint(ids: Iterable) -> str:
    """Order-free SHA-256 of a set of episode ids."""
    text = "\n".join(sorted(str(i) for i in ids))
    return hashlib.sha256(text.encode()).hexdigest()


def _check_disjoint(**splits: Iterable) -> None:
    seen: dict = {}
    for name, ids in splits.items():
        for i in set(ids or ()):
            if i in seen:
                raise CalibrationError(f"episode id {i!r} is in both the {seen[i]} and the {name} split")
            seen[i] = name


EXPERT_STATES, ON_POLICY = "expert-states", "on-policy"


@dataclass(frozen=True)
class Calibration:
    """The calibrated artifact: plain JSON, never unpickled.

    ``distribution``: which decisions q̂ was calibrated on, so that a report can say where
    its guarantee holds: ``expert-states`` (the scripted expert's states, the paper's) or
    ``on-policy`` (the frozen policy's own closed-loop states under ``condition``, one
    decision per episode drawn by ``decision_law``; :mod:`fabrivla_rl.policies.jcac.on_policy`).
    ``task_max_sigma``: per task, the sorted largest σ of each calibration decision — the
    reference of the task-comparable risk score (:meth:`risk`), which needs no A*.

    Examples:
        >>> cal = Calibration("0.1", 9, 2.0, 0.0, "heads/global", "abc", task_max_sigma={"reach-v3": [0.1, 0.2, 0.4]})
        >>> cal.risk("reach-v3", 0.3)  # largest σ above 2 of the task's 3 calibration decisions
        0.5
        >>> cal.label()
        'expert states (nominal)'
    """

    alpha: str
    n: int
    q_hat: float
    sigma_min: float
    head: str  # a reference to the scale head (path or name)
    calibration_fingerprint: str
    fit_fingerprint: str | None = None
    policy_fingerprint: str | None = None  # the frozen policy (config + weights + H_e) it was fitted on
    version: int = ARTIFACT_VERSION
    distribution: str = EXPERT_STATES
    condition: str = "nominal"
    decision_law: str | None = None
    task_max_sigma: dict[str, list[float]] | None = None

    def label(self) -> str:
        """Which states the guarantee is about, in words (reports and the review page show it)."""
        if self.distribution == ON_POLICY:
            law = f"; {self.decision_law}" if self.decision_law else ""
            return f"on-policy states under {self.condition}{law}"
        return f"expert states ({self.condition})"

    def risk(self, task: str, max_sigma: float) -> float:
        """The task-comparable risk of a decision whose largest σ is ``max_sigma``: the share of its
        task's calibration decisions with a largest σ at most it, times n/(n+1) (in [0, 1);
        NaN for a task the artifact holds no calibration decisions of).

        A per-task rank: a task with large actions (large radii everywhere) does not rank above
        one with small actions, and no reference action is needed at deployment. σ is the scale
        head's, so the decision must come from the artifact's head (any q̂ of it: a rank is scale-free).
        """
        sigmas = (self.task_max_sigma or {}).get(task)
        if not sigmas or max_sigma is None or not math.isfinite(max_sigma):
            return math.nan
        return int(np.searchsorted(np.asarray(sigmas), max_sigma, side="right")) / (len(sigmas) + 1)

    def typical_radius(self, task: str) -> float | None:
        """The median largest radius of the task's calibration decisions (env units), for context."""
        sigmas = (self.task_max_sigma or {}).get(task)
        return float(np.median(sigmas) * self.q_hat) if sigmas else None

    def check_policy(self, fingerprint: str, where: str = "") -> None:
        """Refuse to attach this calibration to another policy than the one it was fitted on."""
        if self.policy_fingerprint != fingerprint:
            raise DataError(
                f"the JCAC calibration {where} was fitted on policy {self.policy_fingerprint}, "
                f"not on this one ({fingerprint}); recalibrate it for this checkpoint and H_e"
            )

    def radius(self, sigma: torch.Tensor) -> torch.Tensor:
        return self.q_hat * sigma

    def save(self, path: str | Path) -> None:
        """Write the artifact; a scale head that exists is named relative to the artifact's folder, so
        the artifact's bytes (and the fingerprint a study locks) do not depend on where the run lives."""
        record = asdict(self)
        if self.head and Path(self.head).exists():
            record["head"] = os.path.relpath(Path(self.head).resolve(), Path(path).parent.resolve())
        Path(path).write_text(json.dumps(record, indent=2, sort_keys=True))

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        try:
            raw = json.loads(Path(path).read_text())
            artifact = cls(**raw)
            beside = Path(path).parent / artifact.head
            if artifact.head and not Path(artifact.head).is_absolute() and beside.exists():
                artifact = replace(
                    artifact, head=str(beside)
                )  # named relative to the artifact (older ones: to where they were made)
        except (OSError, ValueError, TypeError) as err:
            raise DataError(f"cannot read calibration artifact {path}: {err}") from err
        if artifact.version == 1:
            raise DataError(
                f"{path} is a version-1 calibration artifact, which records no policy identity; "
                "recalibrate with: fabrivla-rl calibrate"
            )
        if artifact.version != ARTIFACT_VERSION:
            raise DataError(f"{path}: calibration artifact version {artifact.version}, expected {ARTIFACT_VERSION}")
        exact_alpha(artifact.alpha)
        return artifact


def calibrate(
    scores,
    alpha,
    *,
    calibration_ids: Iterable,
    fit_ids: Iterable = (),
    test_ids: Iterable = (),
    sigma_min: float = 0.0,
    head: str = "",
    policy_fingerprint: str | None = None,
    distribution: str = EXPERT_STATES,
    condition: str = "nominal",
    decision_law: str | None = None,
    tasks: list[str] | None = None,
    max_sigma=None,
) -> Calibration:
    """Compute q̂ from calibration scores, refusing splits that share episodes.

    ``tasks`` and ``max_sigma`` (one per calibration decision): the per-task reference of the
    comparable risk score (:meth:`Calibration.risk`).
    """
    if distribution not in (EXPERT_STATES, ON_POLICY):
        raise CalibrationError(f"distribution must be {EXPERT_STATES} or {ON_POLICY}, got {distribution!r}")
    calibration_ids = list(calibration_ids)
    s = torch.as_tensor(scores).flatten()
    if len(calibration_ids) != s.numel():
        raise CalibrationError(f"{s.numel()} scores but {len(calibration_ids)} calibration ids")
    if len(set(calibration_ids)) != len(calibration_ids):
        raise CalibrationError("calibration ids repeat: use one decision per episode")
    _check_disjoint(fit=fit_ids, calibration=calibration_ids, test=test_ids)
    return Calibration(
        alpha=str(exact_alpha(alpha) if not isinstance(alpha, float) else alpha),
        n=s.numel(),
        q_hat=conformal_quantile(s, alpha),
        sigma_min=float(sigma_min),
        head=head,
        calibration_fingerprint=fingerprint(calibration_ids),
        fit_fingerprint=fingerprint(fit_ids) if fit_ids else None,
        policy_fingerprint=policy_fingerprint,
        distribution=distribution,
        condition=condition,
        decision_law=decision_law,
        task_max_sigma=None if tasks is None else per_task_sorted(tasks, max_sigma),
    )


def per_task_sorted(tasks: list[str], values) -> dict[str, list[float]]:
    """``{task: sorted values of its rows}`` (rows in ``tasks`` order)."""
    values = np.asarray(torch.as_tensor(values, dtype=torch.float64)).reshape(-1)
    if len(values) != len(tasks):
        raise CalibrationError(f"{len(values)} values but {len(tasks)} task labels")
    out: dict[str, list[float]] = {}
    for task, v in zip(tasks, values.tolist()):
        out.setdefault(task, []).append(float(v))
    return {task: sorted(v) for task, v in sorted(out.items())}
