"""A JCAC set from decision tables: fit the scale head, save it, calibrate it — the artifact a study reports on.

The fit sees the scale-fit and dev splits only (:mod:`~fabrivla_rl.policies.jcac.fit`); the
conformal quantile the calibration split only (:func:`~fabrivla_rl.policies.jcac.conformal.calibrate`,
which checks the three episode sets are disjoint). The test split is the report's.

Examples:
    >>> fitted = fit_calibrated_head(cfg, data, ids, 0.1, "runs/jcac/heads/transformer")  # doctest: +SKIP
    >>> fitted.artifact.save("runs/jcac/calibration_transformer.json")  # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from fabrivla_rl.policies.jcac.conformal import Calibration, calibrate, joint_scores
from fabrivla_rl.policies.jcac.fit import fit_scale_head, save_head
from fabrivla_rl.policies.jcac.heads import ScaleHeadConfig


@dataclass
class CalibratedHead:
    """A fitted scale head, its calibration artifact, its training history, and the calibration
    decisions' scores and scales σ (what Table 2's scores table records)."""

    head: torch.nn.Module
    artifact: Calibration
    history: dict
    calibration_scores: torch.Tensor
    calibration_sigma: torch.Tensor


def fit_calibrated_head(
    cfg: ScaleHeadConfig,
    data: dict,
    ids: dict,
    alpha: float,
    head_dir: str | Path,
    *,
    fit: dict | None = None,
    policy_fingerprint: str | None = None,
    calibration_tasks: list[str] | None = None,
    progress: bool = True,
) -> CalibratedHead:
    """Fit a head of ``cfg`` on ``data["scale_fit"]`` (early stopping on ``data["dev"]``), save it in
    ``head_dir``, and calibrate it at ``alpha`` on ``data["calibration"]``.

    ``data``: split name -> decisions (:func:`~fabrivla_rl.policies.jcac.decisions.as_decisions`);
    ``ids``: split name -> episode ids (the calibration records them to keep the splits disjoint);
    ``calibration_tasks``: the task of each calibration decision (the artifact then keeps the
    per-task reference of the comparable risk score).
    """
    head, history = fit_scale_head(cfg, data["scale_fit"], data["dev"], progress=progress, **(fit or {}))
    save_head(head, cfg, head_dir)
    cal = data["calibration"]
    with torch.no_grad():
        sigma = head(cal.prefix, cal.context, cal.state)
    scores = joint_scores(cal.reference, cal.prefix, sigma)
    artifact = calibrate(
        scores,
        alpha,
        calibration_ids=ids["calibration"],
        fit_ids=ids["scale_fit"] + ids["dev"],
        test_ids=ids["test"],
        sigma_min=cfg.sigma_min,
        head=str(head_dir),
        policy_fingerprint=policy_fingerprint,
        tasks=calibration_tasks,
        max_sigma=None if calibration_tasks is None else sigma.flatten(1).amax(1),
    )
    return CalibratedHead(head, artifact, history, scores, sigma)
