"""Choosing the scale heads' design on scale-fit and dev decisions only.

Each candidate (a head kind with some choices: input standardisation, σ_min, width) is fit
on scale-fit with early stopping on dev; it is scored by the efficiency the study is about:
the mean radius on dev when dev itself sets the conformal quantile at the study's α (an
in-sample efficiency; calibration and test decisions do not exist yet). The lowest mean
radius wins per kind, dev NLL breaking ties. The result is a frozen :class:`HeadDesign`.
"""

from __future__ import annotations

import itertools

import torch
from tqdm.auto import tqdm

from fabrivla_rl.policies.jcac.conformal import conformal_quantile, joint_scores
from fabrivla_rl.policies.jcac.design import HeadDesign
from fabrivla_rl.policies.jcac.fit import Decisions, fit_scale_head, scale_nll
from fabrivla_rl.policies.jcac.heads import ScaleHeadConfig, make_head

#: The candidates per learned head kind: every combination of these choices.
GRID: dict[str, dict[str, list]] = {
    "transformer": {"standardize": [False, True], "sigma_min": [1e-3, 1e-2], "width": [64, 128]},
    "mlp": {"standardize": [False, True], "sigma_min": [1e-3, 1e-2], "mlp_hidden": [128, 256]},
}
#: Fit settings shared by every candidate (early stopping on dev picks the epoch).
FIT = {"epochs": 300, "lr": 1e-3, "batch_size": 128, "patience": 25, "weight_decay": 1e-4, "seed": 0}


def candidates(grid: dict[str, list]) -> list[dict]:
    names = list(grid)
    return [dict(zip(names, values)) for values in itertools.product(*(grid[n] for n in names))]


def dev_efficiency(head, dev: Decisions, alpha: float) -> tuple[float, float]:
    """``(mean radius, NLL)`` on dev, the radius at dev's own conformal quantile."""
    with torch.no_grad():
        sigma = head(dev.prefix, dev.context, dev.state)
    q = conformal_quantile(joint_scores(dev.reference, dev.prefix, sigma), alpha)
    return float((q * sigma).mean()), float(scale_nll(sigma, dev.reference - dev.prefix))


def select_design(
    scale_fit: Decisions,
    dev: Decisions,
    base: ScaleHeadConfig,
    alpha: float,
    *,
    grid: dict | None = None,
    fit: dict | None = None,
    progress: bool = True,
) -> HeadDesign:
    """Fit every candidate of ``grid`` and freeze the best of each kind (see the module docstring)."""
    grid, fit = grid or GRID, {**FIT, **(fit or {})}
    jobs = [(kind, choice) for kind, g in grid.items() for choice in candidates(g)]
    scores, best = [], {}
    bar = tqdm(jobs, desc="head design (scale-fit + dev)", unit="fit", disable=not progress)
    for kind, choice in bar:
        cfg = ScaleHeadConfig(**{**base.to_dict(), **choice, "kind": kind})
        head, history = fit_scale_head(cfg, scale_fit, dev, progress=False, **fit)
        radius, nll = dev_efficiency(head, dev, alpha)
        row = {"kind": kind, **choice, "dev_mean_radius": radius, "dev_nll": nll, "epochs_run": len(history["dev"])}
        scores.append(row)
        bar.set_postfix(kind=kind, radius=f"{radius:.3f}")
        if kind not in best or (radius, nll) < (best[kind]["dev_mean_radius"], best[kind]["dev_nll"]):
            best[kind] = row
    global_radius, _ = dev_efficiency(make_head(ScaleHeadConfig(**{**base.to_dict(), "kind": "global"})), dev, alpha)
    selection = {
        "splits": {"scale_fit": len(scale_fit), "dev": len(dev)},
        "criterion": "mean radius on dev at dev's own conformal quantile (alpha), then dev NLL",
        "global_dev_mean_radius": global_radius,
        "candidates": scores,
    }
    heads = {kind: {k: row[k] for k in grid[kind]} for kind, row in best.items()}
    return HeadDesign(heads, fit, alpha, selection)
