"""The stress-study report: per condition, success, its drop, JCAC coverage and failure ranking.

Per condition of a declared :class:`~fabrivla_rl.studies.stress.plan.StressPlan`:

* success rate with its Wilson interval and the drop against the clean condition;
* joint coverage of the frozen JCAC set on held-out expert states *under that
  condition*, where the perturbation changes a static state (brightness: the frame;
  state noise: the proprioceptive state). Perturbations of the dynamics (delay, xyz scale,
  displacement) leave an expert state and its reference prefix as they are, so there the
  clean coverage is the one that applies and none is recomputed;
* failure AUROC of the episode-maximum radius (and of the maximum over the first k
  decisions) with its episode-bootstrap CI, and the within-task concordance;
* mean and P90 of the per-decision max radius.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fabrivla_rl.analysis.calibration_metrics import wilson_interval
from fabrivla_rl.analysis.failure_ranking import failure_auroc, within_task_concordance
from fabrivla_rl.data.tables import write_tables

#: The paper's §5.3 numbers (FabriVLA-0.9B on MT50, an RTX 5090), shown beside ours.
PAPER = {
    "clean_auroc": (0.664, 0.577, 0.745),
    "displacement_success": (91.0, 15.0),
    "displacement_auroc": (0.747, 0.619, 0.861),
    "other_conditions_max_drop_points": 4.0,
}


def stress_report(plan, lock: dict, coverage: dict, seconds: float | None = None) -> dict:
    """Write ``stress_report.json``, ``.md`` and ``.png`` into ``plan.out``, and the compact tables it is
    computed from beside them; return the report."""
    from fabrivla_rl.data import RunBuffer

    out = Path(plan.out)
    run = RunBuffer(out / "run")
    episodes = run.episodes_frame()
    report = build_stress_report(plan, lock, coverage, episodes, run.decisions_frame(), seconds)
    (out / "stress_report.json").write_text(json.dumps(report, indent=2))
    write_tables(out)
    (out / "stress_report.md").write_text(to_markdown(report))
    plot(report, episodes, out / "stress_report.png")
    return report


def build_stress_report(plan, lock: dict, coverage: dict, episodes, decisions, seconds: float | None = None) -> dict:
    """The report from the episode and decision tables (a run buffer's, or the committed compact tables)."""
    clean = None
    conditions = {}
    for condition in plan.conditions:
        ep = episodes[episodes["condition"] == condition]
        failed = ~ep["success"].to_numpy(dtype=bool)
        n, wins = len(ep), int((~failed).sum())
        lo, hi = wilson_interval(wins, n) if n else (float("nan"), float("nan"))
        row = {
            "episodes": n,
            "successes": wins,
            "success": wins / n if n else float("nan"),
            "success_wilson95": [lo, hi],
            "episodes_failed_to_run": int(ep["failed"].sum()),
        }
        scores = ep["max_radius"].to_numpy(dtype=float)
        if np.isfinite(scores).all() and n:
            row["auroc_max_radius"] = failure_auroc(scores, failed, n_boot=plan.n_boot, seed=plan.seed)
            row["auroc_max_radius_first_k"] = failure_auroc(
                ep["max_radius_first_k"].to_numpy(dtype=float), failed, n_boot=plan.n_boot, seed=plan.seed
            )
            row["within_task_concordance"] = within_task_concordance(scores, failed, ep["task"].to_numpy())
        dec = decisions[decisions["condition"] == condition]["max_radius"].to_numpy(dtype=float)
        row["decision_max_radius"] = {
            "mean": float(np.mean(dec)) if len(dec) else None,
            "p90": float(np.percentile(dec, 90)) if len(dec) else None,
        }
        row["coverage"] = coverage.get(condition)
        conditions[condition] = row
        if condition == "nominal":
            clean = row["success"]
    for row in conditions.values():
        row["success_drop_points"] = 100 * (clean - row["success"])
    report = {
        "plan": plan.to_dict(),
        "fingerprints": lock,
        "paper": PAPER,
        "conditions": conditions,
        "first_k": plan.first_k,
        "seconds": seconds,
    }
    return report


def _auroc_cell(r: dict | None) -> str:
    if not r:
        return "—"
    if not r["defined"]:
        return f"not defined ({r['n_failures']} failures, {r['n_successes']} successes)"
    lo, hi = r["ci95"] or (float("nan"), float("nan"))
    return f"{r['auroc']:.3f} ({lo:.3f}–{hi:.3f})"


def to_markdown(report: dict) -> str:
    plan = report["plan"]
    lines = [
        f"## Stress study: {plan['tasks']} × {plan['episodes']} episodes per condition ({plan['split']} split)",
        "",
        f"Policy `{plan['policy']}` ({report['fingerprints']['policy']}), JCAC `{plan['jcac']}` "
        f"({report['fingerprints']['calibration']}), plan {report['fingerprints']['plan']}; all held fixed "
        "across conditions. AUROC: episode max radius for eventual failure (non-success = positive), 95% "
        f"episode-bootstrap CI ({plan['n_boot']} resamples).",
        "",
        "| condition | success (95% Wilson) | drop (points) | JCAC coverage at expert states | AUROC max radius "
        f"| AUROC first {report['first_k']} | within-task concordance | mean / P90 decision max radius |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in report["conditions"].items():
        lo, hi = r["success_wilson95"]
        cov = r["coverage"]
        cov_cell = (
            "—"
            if not cov
            else (
                f"{cov['coverage']:.3f} ({cov['wilson95'][0]:.3f}–{cov['wilson95'][1]:.3f}, n={cov['n']})"
                if cov["applies"]
                else "clean applies (dynamics)"
            )
        )
        conc = r.get("within_task_concordance", {}) or {}
        conc_cell = "—" if conc.get("concordance") is None else f"{conc['concordance']:.3f} ({conc['pairs']} pairs)"
        radius = r["decision_max_radius"]
        radius_cell = "—" if radius["mean"] is None else f"{radius['mean']:.3f} / {radius['p90']:.3f}"
        lines.append(
            f"| `{name}` | {r['success']:.3f} ({lo:.3f}–{hi:.3f}), {r['successes']}/{r['episodes']} | "
            f"{r['success_drop_points']:+.1f} | {cov_cell} | {_auroc_cell(r.get('auroc_max_radius'))} | "
            f"{_auroc_cell(r.get('auroc_max_radius_first_k'))} | {conc_cell} | {radius_cell} |"
        )
    p = report["paper"]
    lines += [
        "",
        f"The paper (FabriVLA-0.9B, MT50, 500 clean rollouts): clean AUROC {p['clean_auroc'][0]} "
        f"({p['clean_auroc'][1]}–{p['clean_auroc'][2]}); displacement: success {p['displacement_success'][0]}% "
        f"→ {p['displacement_success'][1]}%, AUROC {p['displacement_auroc'][0]} ({p['displacement_auroc'][1]}–"
        f"{p['displacement_auroc'][2]}); the other four conditions cost at most "
        f"{p['other_conditions_max_drop_points']} points of success.",
    ]
    if report.get("seconds"):
        lines.append(f"\nTotal time of this run: {report['seconds'] / 60:.1f} min.")
    return "\n".join(lines) + "\n"


def plot(report: dict, episodes, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(report["conditions"])
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for i, name in enumerate(names):
        r = report["conditions"][name].get("auroc_max_radius")
        if r and r["defined"] and r["ci95"]:
            axes[0].errorbar(
                i,
                r["auroc"],
                yerr=[[r["auroc"] - r["ci95"][0]], [r["ci95"][1] - r["auroc"]]],
                fmt="o",
                capsize=4,
                color="tab:blue",
            )
        else:
            axes[0].text(i, 0.5, "n/d", ha="center", color="grey")
    axes[0].axhline(0.5, color="grey", ls=":", lw=0.8)
    axes[0].set(
        xticks=range(len(names)),
        ylim=(0, 1),
        ylabel="failure AUROC of episode max radius",
        title="Closed-loop failure ranking per condition (95% CI)",
    )
    axes[0].set_xticklabels(names, rotation=30, ha="right", fontsize=8)
    data, labels, colours = [], [], []
    for name in names:
        ep = episodes[episodes["condition"] == name]
        for ok, colour in ((True, "tab:green"), (False, "tab:red")):
            values = ep[ep["success"] == ok]["max_radius"].dropna().to_numpy()
            data.append(values if len(values) else np.array([np.nan]))
            labels.append(f"{name}\n{'success' if ok else 'failure'}")
            colours.append(colour)
    box = axes[1].boxplot(data, patch_artist=True, tick_labels=labels, showfliers=False)
    for patch, colour in zip(box["boxes"], colours):
        patch.set_facecolor(colour)
        patch.set_alpha(0.5)
    axes[1].set(ylabel="episode max radius (env units)", title="Episode max radius: successes vs failures")
    axes[1].tick_params(axis="x", labelsize=6, rotation=60)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
