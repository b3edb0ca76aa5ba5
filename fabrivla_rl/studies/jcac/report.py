"""The calibration study (Table 2): global radius vs MLP head vs JCAC on expert-state decisions.

Heads are fit on the scale-fit split with early stopping on dev (with the choices of a
frozen :class:`~fabrivla_rl.policies.jcac.design.HeadDesign` when one is given); each is
calibrated on the calibration split and scored once on the test split. Besides Table 2 the
report gives coverage per task (the guarantee is marginal: it may fail inside a task while
holding overall) and the radius–residual scatter coloured by task. Radii are in env action
units.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from fabrivla_rl.analysis.calibration_metrics import coverage_by_group, coverage_curve, joint_inside, table2_row
from fabrivla_rl.data.tables import write_table
from fabrivla_rl.policies.jcac.calibrated import fit_calibrated_head
from fabrivla_rl.policies.jcac.conformal import conformal_quantile, joint_scores
from fabrivla_rl.policies.jcac.decisions import as_decisions, episode_ids
from fabrivla_rl.policies.jcac.heads import ScaleHeadConfig

METHODS = {"global": "Global radius", "mlp": "MLP head", "transformer": "JCAC"}
#: per method and decision of the calibration and test splits: score, scales, largest residual
SCORES_TABLE = "scores.parquet"
ALPHA_GRID = [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5]


def run_calibration_study(
    tables: dict,
    alpha: float,
    out: Path,
    base: ScaleHeadConfig,
    *,
    tasks: list[str],
    policy_fingerprint: str | None = None,
    epochs: int = 200,
    design=None,
    progress: bool = True,
) -> dict:
    """``tables``: split name (scale_fit, dev, calibration, test) -> decision TensorDict.

    ``tasks``: the task table the rows' ``task_index`` indexes; ``policy_fingerprint``:
    the frozen policy's identity, recorded in every calibration artifact; ``design``: a
    frozen head design (else ``base`` and ``epochs`` for every kind).
    """
    out.mkdir(parents=True, exist_ok=True)
    data = {k: as_decisions(v) for k, v in tables.items()}
    ids = {k: episode_ids(v, tasks) for k, v in tables.items()}
    report = {
        "alpha": alpha,
        "units": "env action units",
        "policy_fingerprint": policy_fingerprint,
        "head_design": None if design is None else design.fingerprint(),
        "n": {k: len(v) for k, v in data.items()},
        "methods": {},
    }
    curves, scatter = {}, {}
    sigmas, score_rows = {}, []
    test_tasks = [tasks[i] for i in tables["test"]["task_index"].tolist()]
    scored = ("calibration", "test")
    largest_residual = {s: (data[s].reference - data[s].prefix).abs().flatten(1).max(1).values for s in scored}
    for kind, label in METHODS.items():
        cfg = replace(base, kind=kind) if design is None else design.config(kind, base)
        fit = {"epochs": epochs} if design is None else design.fit
        fitted = fit_calibrated_head(
            cfg,
            data,
            ids,
            alpha,
            out / "heads" / kind,
            fit=fit,
            policy_fingerprint=policy_fingerprint,
            calibration_tasks=[tasks[i] for i in tables["calibration"]["task_index"].tolist()],
            progress=progress,
        )
        head, history, art, cal_scores = fitted.head, fitted.history, fitted.artifact, fitted.calibration_scores
        art.save(out / f"calibration_{kind}.json")
        test = data["test"]
        with torch.no_grad():
            sigma_test = head(test.prefix, test.context, test.state)
        sigmas[kind] = (art, sigma_test)
        test_scores = joint_scores(test.reference, test.prefix, sigma_test).numpy()
        curves[label] = coverage_curve(test_scores, cal_scores.numpy(), ALPHA_GRID, conformal_quantile)
        for split, scores, sigma in (
            ("calibration", cal_scores, fitted.calibration_sigma),
            ("test", test_scores, sigma_test),
        ):
            rows = _score_rows(scores, sigma, largest_residual[split], tables[split], tasks)
            score_rows.append(rows.assign(split=split, method=label)[["split", "method", *rows.columns]])
        report["methods"][label] = {
            "q_hat": art.q_hat,
            "head_parameters": sum(p.numel() for p in head.parameters()),
            "dev_nll": history["dev"][-1] if history["dev"] else None,
        }
    test = data["test"]
    residual = (test.reference - test.prefix).abs().numpy()
    global_art, global_sigma = sigmas["global"]
    global_radius = float(global_art.q_hat)
    for kind, label in METHODS.items():
        art, sig = sigmas[kind]
        radius = (art.q_hat * sig).numpy()
        report["methods"][label] |= table2_row(radius, residual, global_radius)
        report["methods"][label]["per_task"] = coverage_by_group(joint_inside(radius, residual), test_tasks, 1 - alpha)
        scatter[label] = (radius.reshape(len(radius), -1).max(1), residual.reshape(len(residual), -1).max(1))
    report["coverage_vs_alpha"] = {"alphas": ALPHA_GRID, **curves}
    write_table(pd.concat(score_rows, ignore_index=True), out / "tables" / SCORES_TABLE)
    (out / "calibration_report.json").write_text(json.dumps(report, indent=2))
    (out / "calibration_report.md").write_text(to_markdown(report))
    plot(scatter, curves, out)
    if len(set(test_tasks)) > 1:
        plot_by_task(*scatter[METHODS["transformer"]], test_tasks, global_radius, out / "radius_by_task.png")
    return report


def _score_rows(scores, sigma, largest_residual, table, tasks: list[str]) -> pd.DataFrame:
    """One row per decision of a split under one method: what Table 2 is computed from, without the prefixes.

    A decision is covered iff its score <= q̂; its radii are q̂ times its scales, so coverage, q̂ and
    the radius columns of Table 2 follow from these rows (``fabrivla_rl.reproduce.headlines``).
    """
    sigma = sigma.flatten(1)
    return pd.DataFrame(
        {
            "task": [tasks[i] for i in table["task_index"].tolist()],
            "seed": table["seed"].tolist(),  # the episode's layout seed: (task, seed) names it
            "score": np.asarray(scores, dtype=np.float64),
            "sigma_mean": sigma.double().mean(1).numpy(),
            "sigma_max": sigma.max(1).values.double().numpy(),
            "max_residual": largest_residual.double().numpy(),
        }
    )


def to_markdown(report: dict) -> str:
    alpha = report["alpha"]
    lines = [
        f"## Joint-prefix calibration at α = {alpha} (target coverage {1 - alpha:.0%})",
        "",
        f"Decisions: {report['n']}. Radii and residuals in {report['units']}; one decision per episode.",
        "",
        "| method | coverage | 95% Wilson | mean radius | P90 max | P95 max | corr. | tighter than global | global / method |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, m in report["methods"].items():
        lo, hi = m["coverage_wilson95"]
        lines.append(
            f"| {label} | {m['coverage']:.3f} | {lo:.3f}–{hi:.3f} | {m['mean_radius']:.3f} | {m['p90_max_radius']:.3f} | "
            f"{m['p95_max_radius']:.3f} | {m['pearson_max_radius_vs_max_residual']:.3f} | "
            f"{m['tighter_than_global_everywhere']:.1%} | {m['global_to_method_mean_radius']:.2f} |"
        )
    lines += per_task_markdown(report, 1 - alpha)
    return "\n".join(lines) + "\n"


def per_task_markdown(report: dict, target: float) -> list[str]:
    """Coverage per task of every method, marking tasks whose Wilson interval lies below the target."""
    methods = report["methods"]
    tasks = list(next(iter(methods.values())).get("per_task", {}))
    if len(tasks) < 2:
        return []
    lines = [
        "",
        f"Coverage per task on the test split (target {target:.0%}; the guarantee is marginal over "
        "tasks; ▼: the task's 95% Wilson interval lies below the target):",
        "",
        "| task | n | " + " | ".join(methods) + " |",
        "|---|---|" + "---|" * len(methods),
    ]
    for task in tasks:
        cells = []
        for m in methods.values():
            row = m["per_task"][task]
            cells.append(f"{row['coverage']:.3f}{' ▼' if row['below_target'] else ''}")
        lines.append(f"| {task} | {methods[next(iter(methods))]['per_task'][task]['n']} | " + " | ".join(cells) + " |")
    return lines


def plot_by_task(
    max_radius: np.ndarray, max_residual: np.ndarray, tasks: list[str], global_radius: float, path: Path
) -> None:
    """JCAC's per-decision max radius against the max residual, one colour per task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    floor = 1e-4
    names = list(dict.fromkeys(tasks))
    colours = plt.get_cmap("tab10" if len(names) <= 10 else "tab20")
    tasks = np.asarray(tasks)
    for i, name in enumerate(names):
        m = tasks == name
        ax.scatter(
            np.maximum(max_radius[m], floor),
            np.maximum(max_residual[m], floor),
            s=10,
            alpha=0.7,
            color=colours(i % colours.N),
            label=name,
        )
    lim = max(max_radius.max(), max_residual.max(), global_radius)
    low = max(floor, min(max_radius.min(), max_residual[max_residual > 0].min(initial=lim)))
    ax.plot([low, lim], [low, lim], "k--", lw=0.8, label="residual = radius")
    ax.axvline(global_radius, color="grey", lw=0.8, ls=":", label="global radius")
    ax.set(
        xscale="log",
        yscale="log",
        xlabel="JCAC per-decision max radius (env units)",
        ylabel="per-decision max |A* − Â|",
        title="JCAC radius vs residual on the test split, by task",
    )
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot(scatter: dict, curves: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    floor = 1e-4  # log axes: exact-zero residuals are drawn at the floor
    for label, (rad, res) in scatter.items():
        axes[0].scatter(np.maximum(rad, floor), np.maximum(res, floor), s=8, alpha=0.6, label=label)
    lim = max(max(r.max(), s.max()) for r, s in scatter.values())
    low = max(floor, min(r.min() for r, _ in scatter.values()))
    axes[0].plot([low, lim], [low, lim], "k--", lw=0.8, label="residual = radius")
    axes[0].set_xscale("log")
    axes[0].set_yscale("log")
    axes[0].set_xlabel("per-decision max radius (env units)")
    axes[0].set_ylabel("per-decision max |A* − Â|")
    axes[0].legend(fontsize=8)
    targets = [1 - a for a in ALPHA_GRID]
    for label, cov in curves.items():
        axes[1].plot(targets, cov, marker="o", label=label)
    axes[1].plot(targets, targets, "k--", lw=0.8, label="nominal")
    axes[1].set_xlabel("target coverage 1 − α")
    axes[1].set_ylabel("empirical joint coverage (test)")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "calibration_report.png", dpi=120)
    plt.close(fig)
