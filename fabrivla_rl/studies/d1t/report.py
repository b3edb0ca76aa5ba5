"""Report of the D1-T deployment study: Table 4's shape, per-trial results and score traces.

Reads the run buffer the study wrote (:mod:`fabrivla_rl.studies.d1t`) and scores
every stored decision's pooled context with the frozen monitor
(:class:`~fabrivla_rl.policies.context_shift.ContextShiftMonitor`). Per layout: trials,
successes, the mean of the episode-mean context scores and the decisions above the fixed
threshold τ. The AUROC of the episode-mean score separating the obstacle trials from the
clean ones comes with a bootstrap CI stratified by layout
(:func:`~fabrivla_rl.analysis.failure_ranking.failure_auroc`, as in the stress study); the
same is reported for JCAC's episode-mean max radius, the other score of the same query.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fabrivla_rl.analysis.calibration_metrics import wilson_interval
from fabrivla_rl.analysis.failure_ranking import failure_auroc
from fabrivla_rl.data.tables import write_tables
from fabrivla_rl.studies.table_cells import auroc_cell

#: Table 4 of the paper (real D1-T, 10 trials per layout, matched night-time lighting) and §5.5's latency.
PAPER = {
    "tau": 0.0393,
    "auroc": 0.970,
    "auroc_ci95": [0.880, 1.000],
    "rows": {
        "clean": {"trials": 10, "successes": 10, "mean_score": 0.02878, "above": 34, "decisions": 223},
        "obstacle": {"trials": 10, "successes": 1, "mean_score": 0.03795, "above": 318, "decisions": 738},
    },
    "latency_ms": {"median": 220.5, "p90": 225.7, "jcac_head": 0.481, "card": "NVIDIA GeForce RTX 5090"},
}


def trial_table(run_dir: Path, monitor, labels: dict[str, str]):
    """``(episodes, decisions)`` DataFrames with the context score of every decision and each trial's summary."""
    from fabrivla_rl.data import RunBuffer

    run = RunBuffer(run_dir)
    decisions = run.decisions_frame().sort_values(["item", "decision"]).reset_index(drop=True)
    episodes = run.episodes_frame()
    episodes = episodes[~episodes["failed"]].reset_index(drop=True)
    decisions = decisions[decisions["item"].isin(episodes["item"])].reset_index(drop=True)
    decisions["context_score"] = monitor.score(np.stack(decisions["context"].to_numpy()))
    decisions["above"] = decisions["context_score"] > monitor.threshold
    by_condition = {c: label for label, c in labels.items()}
    per_item = decisions.groupby("item").agg(
        mean_score=("context_score", "mean"),
        n_above=("above", "sum"),
        n_decisions=("decision", "count"),
        mean_max_radius=("max_radius", "mean"),
    )
    episodes = episodes.merge(per_item, left_on="item", right_index=True)
    episodes["layout"] = episodes["condition"].map(by_condition)
    return episodes, decisions


def d1t_report(plan, lock: dict, seconds: dict | None = None) -> dict:
    """Write ``d1t_report.json``, ``.md`` and ``.png`` into ``plan.out``; return the report."""
    from fabrivla_rl.policies.context_shift import ContextShiftMonitor

    out = Path(plan.out)
    monitor = ContextShiftMonitor.load(plan.context_monitor)
    labels = plan.layouts()
    episodes, decisions = trial_table(out / "run", monitor, labels)
    rows = {}
    for label in labels:
        g = episodes[episodes["layout"] == label]
        wins = int(g["success"].sum())
        rows[label] = {
            "condition": labels[label],
            "trials": int(len(g)),
            "successes": wins,
            "success_wilson95": list(wilson_interval(wins, len(g))) if len(g) else None,
            "mean_score": float(g["mean_score"].mean()) if len(g) else None,
            "above": int(g["n_above"].sum()),
            "decisions": int(g["n_decisions"].sum()),
            "mean_max_radius": float(g["mean_max_radius"].mean()) if len(g) else None,
        }
    pair = episodes[episodes["layout"].isin(["clean", "obstacle"])]
    shifted = (pair["layout"] == "obstacle").to_numpy()
    strata = pair["layout"].to_numpy()
    kw = {"n_boot": plan.n_boot, "seed": plan.seed}
    report = {
        "study": plan.STUDY,
        "plan": plan.to_dict(),
        "lock": lock["fingerprints"],
        "seconds": seconds,
        "monitor": {
            "path": plan.context_monitor,
            "k": monitor.k,
            "alpha": monitor.alpha,
            "tau": monitor.threshold,
            "fit_contexts": int(len(monitor.fit_contexts)),
        },
        "rows": rows,
        "auroc_context": failure_auroc(pair["mean_score"].to_numpy(dtype=float), shifted, strata=strata, **kw),
        "auroc_radius": failure_auroc(pair["mean_max_radius"].to_numpy(dtype=float), shifted, strata=strata, **kw),
        "failure_auroc_context": failure_auroc(
            pair["mean_score"].to_numpy(dtype=float), ~pair["success"].to_numpy(dtype=bool), **kw
        ),
        "trials": [
            {
                "layout": e.layout,
                "seed": int(e.seed),
                "success": bool(e.success),
                "length": int(e.length),
                "mean_score": float(e.mean_score),
                "above": int(e.n_above),
                "decisions": int(e.n_decisions),
                "mean_max_radius": float(e.mean_max_radius),
            }
            for e in episodes.sort_values(["layout", "seed"]).itertuples()
        ],
        "latency_ms": _latency(decisions),
        "paper": PAPER,
    }
    (out / "d1t_report.json").write_text(json.dumps(report, indent=2))
    write_tables(out)  # the compact tables it is computed from, beside it
    (out / "d1t_report.md").write_text(to_markdown(report))
    plot(report, decisions, episodes, out / "d1t_report.png")
    return report


def _latency(decisions) -> dict | None:
    if "latency_s" not in decisions or not np.isfinite(decisions["latency_s"].to_numpy(dtype=float)).any():
        return None
    ms = decisions["latency_s"].to_numpy(dtype=float) * 1000
    ms = ms[np.isfinite(ms)]
    return {"median": float(np.median(ms)), "p90": float(np.percentile(ms, 90)), "decisions": int(len(ms))}


def _num(value, fmt: str = ".5f") -> str:
    return "—" if value is None or not np.isfinite(value) else format(value, fmt)


def to_markdown(r: dict) -> str:
    p, m = r["paper"], r["monitor"]
    lines = [
        "## D1-T deployment study: context-shift score, clean vs obstacle layout (Table 4)",
        "",
        f"Policy `{r['plan']['policy']}` + JCAC `{r['plan']['jcac']}`, frozen; context-shift monitor "
        f"`{m['path']}` (k = {m['k']} nearest of {m['fit_contexts']} scale-fit contexts, cosine; τ = "
        f"**{m['tau']:.4f}**, the finite-sample {1 - m['alpha']:.0%} conformal quantile of the calibration split). "
        f"Simulated D1-T-like arm (authored MJCF), `{r['plan']['split']}` layouts, {r['plan']['episodes']} trials per "
        f"layout. Logging only. Plan fingerprint `{r['lock']['plan']}`. **A different model, scale and robot "
        "(simulated) from the paper's.**",
        "",
        "| condition | N | success | mean (episode-mean score) | > τ | mean max radius |",
        "|---|---|---|---|---|---|",
    ]
    for label, row in r["rows"].items():
        lines.append(
            f"| {label} (`{row['condition']}`) | {row['trials']} | {row['successes']}/{row['trials']} | "
            f"{_num(row['mean_score'])} | {row['above']}/{row['decisions']} | {_num(row['mean_max_radius'], '.3f')} |"
        )
    lines += [
        "",
        "Paper (Table 4, real D1-T, τ = 0.0393):",
        "",
        "| condition | N | success | mean | > τ |",
        "|---|---|---|---|---|",
    ]
    for label, row in p["rows"].items():
        lines.append(
            f"| {label} | {row['trials']} | {row['successes']}/{row['trials']} | {row['mean_score']:.5f} | "
            f"{row['above']}/{row['decisions']} |"
        )
    lines += [
        "",
        f"- AUROC of the episode-mean context score, obstacle vs clean (95% bootstrap stratified by layout): "
        f"**{auroc_cell(r['auroc_context'])}**; paper {p['auroc']:.3f} ({p['auroc_ci95'][0]:.3f}–{p['auroc_ci95'][1]:.3f}).",
        f"- The same for JCAC's episode-mean max radius (the other output of the same query): {auroc_cell(r['auroc_radius'])}.",
        f"- Episode-mean context score ranking task failure over both layouts: {auroc_cell(r['failure_auroc_context'])}.",
    ]
    if r.get("latency_ms"):
        lat = r["latency_ms"]
        lines.append(
            f"- Policy + JCAC query in the collector, this CPU: median {lat['median']:.1f} ms, P90 "
            f"{lat['p90']:.1f} ms over {lat['decisions']} decisions (paper: {p['latency_ms']['median']} / "
            f"{p['latency_ms']['p90']} ms on an {p['latency_ms']['card']})."
        )
    lines += [
        "",
        "Per trial:",
        "",
        "| layout | seed | success | steps | decisions | > τ | mean score | mean max radius |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for t in r["trials"]:
        lines.append(
            f"| {t['layout']} | {t['seed']} | {'yes' if t['success'] else 'no'} | {t['length']} | "
            f"{t['decisions']} | {t['above']} | {t['mean_score']:.5f} | {t['mean_max_radius']:.3f} |"
        )
    if r.get("seconds"):
        lines += ["", f"Wall time on this machine: {r['seconds']['run']:.0f} s of trials (this invocation)."]
    return "\n".join(lines) + "\n"


def plot(r: dict, decisions, episodes, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tau = r["monitor"]["tau"]
    colours = {label: f"C{i}" for i, label in enumerate(r["rows"])}
    layout_of = dict(zip(episodes["item"], episodes["layout"]))
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.2), gridspec_kw={"width_ratios": [2.2, 1]})
    ax = axes[0]
    seen = set()
    for item, d in decisions.groupby("item"):
        label = layout_of.get(item)
        ax.plot(
            d["decision"],
            d["context_score"],
            color=colours[label],
            alpha=0.6,
            lw=1.2,
            label=label if label not in seen else None,
        )
        seen.add(label)
    ax.axhline(tau, ls="--", color="k", lw=1, label=f"τ = {tau:.4f}")
    ax.set(xlabel="decision", ylabel="context score (mean cosine distance, k = 5)", title="Score trace per trial")
    ax.legend(fontsize=8)
    ax = axes[1]
    for i, label in enumerate(r["rows"]):
        g = episodes[episodes["layout"] == label]
        jitter = np.linspace(-0.15, 0.15, max(len(g), 1))[: len(g)]
        marks = np.where(g["success"].to_numpy(dtype=bool), "o", "x")
        for x, y, mk in zip(i + jitter, g["mean_score"], marks):
            ax.scatter(x, y, color=colours[label], marker=mk, s=28)
    ax.axhline(tau, ls="--", color="k", lw=1)
    ax.set(
        xticks=range(len(r["rows"])),
        xticklabels=[label.replace("reference: ", "ref: ") for label in r["rows"]],
        ylabel="episode-mean score",
        title="Per trial (o success, x failure)",
    )
    fig.suptitle(f"D1-T deployment (simulated): AUROC obstacle vs clean {auroc_cell(r['auroc_context'])}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
