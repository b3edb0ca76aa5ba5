"""Report of the LIBERO-Safety-style study: JSON + Markdown + PNG beside the paper's numbers.

Reads the run buffers the study wrote (:mod:`fabrivla_rl.studies.libero_safety.report`);
every statistic comes from :mod:`fabrivla_rl.analysis` (AUROC with an episode bootstrap,
selective risk, concordance, event windows).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fabrivla_rl.analysis.calibration_metrics import wilson_interval
from fabrivla_rl.analysis.event_windows import Rollout, event_windows
from fabrivla_rl.analysis.failure_ranking import failure_auroc, within_task_concordance
from fabrivla_rl.analysis.selective_risk import selective_risk_curve
from fabrivla_rl.data.tables import write_tables

#: §5.3, LIBERO-Safety (FabriVLA + JCAC, H5 execution).
PAPER = {
    "episodes": 600,
    "prevalence": 0.275,
    "auroc": 0.674,
    "auroc_ci95": [0.626, 0.721],
    "half_retained_risk": 0.190,
    "concordance": 0.616,
    "h10_auroc": 0.782,
}


def load_rollouts(run_dir: Path, episodes=None) -> list[Rollout]:
    """One :class:`Rollout` per episode of a run buffer (decisions in order, events from the monitor).

    ``episodes``: the run's episode table, when the caller has read it already.
    """
    from fabrivla_rl.data import RunBuffer

    run = RunBuffer(run_dir)
    episodes = run.episodes_frame() if episodes is None else episodes
    decisions = run.decisions_frame().sort_values(["item", "decision"])
    by_item = {item: d for item, d in decisions.groupby("item")}
    out = []
    for ep in episodes.itertuples():
        d = by_item.get(ep.item)
        if d is None:
            continue
        onsets = ep.constraint_onsets or []
        out.append(
            Rollout(
                episode=int(ep.item),
                configuration=f"{ep.task}/{ep.seed}",
                length=int(ep.length),
                decision_steps=d["step"].to_numpy(),
                executed_steps=d["executed_steps"].to_numpy(),
                max_radius=d["max_radius"].to_numpy(dtype=float),
                events=tuple(sorted({int(s) for s in onsets if s >= 0})),
            )
        )
    return out


def event_study(rollouts: list[Rollout], window: int, *, n_boot: int, seed: int) -> dict:
    """Event windows against matched controls and their AUROC (events positive)."""
    windows = event_windows(rollouts, window)
    scores, is_event = np.asarray(windows["scores"], dtype=float), np.asarray(windows["is_event"], dtype=bool)
    auroc = (
        failure_auroc(scores, is_event, n_boot=n_boot, seed=seed)
        if len(scores)
        else {"defined": False, "auroc": None, "ci95": None, "reason": "no valid event window"}
    )
    return {
        "window": window,
        "events": len(windows["events"]),
        "valid_events": windows["valid_events"],
        "controls": int((~is_event).sum()),
        "auroc": auroc,
        "invalid_reasons": sorted({e["why"] for e in windows["events"] if not e["valid"]}),
    }


def libero_safety_report(plan, lock: dict, window: dict, seconds: dict | None = None) -> dict:
    """Write ``libero_safety_report.json``, ``.md`` and ``.png`` into ``plan.out``; return the report."""
    from fabrivla_rl.data import RunBuffer

    out = Path(plan.out)
    run = RunBuffer(out / "run")
    all_episodes = run.episodes_frame()
    ep = all_episodes[~all_episodes["failed"]]
    failed = ~ep["success"].to_numpy(dtype=bool)
    score = ep["max_radius_first_k"].to_numpy(dtype=float)
    configs = (ep["task"] + "/" + ep["seed"].astype(str)).to_numpy()
    n = len(ep)
    events = ep["constraint_events"].fillna(0).to_numpy(dtype=int)
    lo, hi = wilson_interval(int((~failed).sum()), n)
    per_task = {}
    for task, g in ep.groupby("task"):
        f = ~g["success"].to_numpy(dtype=bool)
        per_task[task] = {
            "episodes": len(g),
            "success": float(1 - f.mean()),
            "episodes_with_event": float((g["constraint_events"].fillna(0) > 0).mean()),
            "auroc": failure_auroc(
                g["max_radius_first_k"].to_numpy(dtype=float), f, n_boot=plan.n_boot, seed=plan.seed
            ),
        }
    kinds = {"contact": 0, "displaced": 0}
    for onsets in ep["constraint_onsets"]:
        for slot, step in enumerate(onsets or []):
            if step >= 0:
                kinds["contact" if slot % 2 == 0 else "displaced"] += 1
    rollouts = load_rollouts(out / "run", all_episodes)
    events_by_window = {str(w): event_study(rollouts, w, n_boot=plan.n_boot, seed=plan.seed) for w in plan.windows}
    report = {
        "study": plan.STUDY,
        "plan": plan.to_dict(),
        "lock": lock["fingerprints"],
        "seconds": seconds,
        "episodes": n,
        "configurations": int(len(set(configs))),
        "rollouts_per_configuration": plan.rollouts,
        "success": float(1 - failed.mean()) if n else None,
        "success_wilson95": [lo, hi],
        "prevalence": float(failed.mean()) if n else None,
        "episodes_with_event": float((events > 0).mean()) if n else None,
        "events_by_kind": kinds,
        "failure_given_event": float(failed[events > 0].mean()) if (events > 0).any() else None,
        "failure_given_no_event": float(failed[events == 0].mean()) if (events == 0).any() else None,
        "primary_score": f"max JCAC radius over the first {plan.first_k} decisions",
        "auroc": failure_auroc(score, failed, n_boot=plan.n_boot, seed=plan.seed),
        "auroc_whole_episode": failure_auroc(
            ep["max_radius"].to_numpy(dtype=float), failed, n_boot=plan.n_boot, seed=plan.seed
        ),
        "selective_risk": selective_risk_curve(score, failed, n_boot=plan.n_boot, seed=plan.seed),
        "concordance_within_configurations": _concordance(score, failed, configs),
        "event_window": window,
        "event_windows": events_by_window,
        "per_task": per_task,
        "paper": PAPER,
    }
    (out / "libero_safety_report.json").write_text(json.dumps(report, indent=2, default=_plain))
    write_tables(out)  # the compact tables it is computed from, beside it
    (out / "libero_safety_report.md").write_text(to_markdown(report))
    plot(report, rollouts, out / "libero_safety_report.png")
    return report


def _concordance(score, failed, configs) -> dict:
    """Pooled pair-weighted concordance within configurations, and how many hold both outcomes."""
    result = within_task_concordance(score, failed, configs)
    per_configuration = result.pop("per_task")
    result["configurations_with_both_outcomes"] = sum(v is not None for v in per_configuration.values())
    return result


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(type(value))


def _auc(r: dict) -> str:
    if not r or not r.get("defined"):
        return "n/a"
    ci = r.get("ci95")
    return f"{r['auroc']:.3f}" + (f" ({ci[0]:.3f}–{ci[1]:.3f})" if ci else "")


def to_markdown(r: dict) -> str:
    p, sr, con = r["paper"], r["selective_risk"], r["concordance_within_configurations"]
    frozen = str(r["event_window"]["window"])
    lines = [
        "## LIBERO-Safety-style study: task-failure ranking, selective risk, event-aligned ranking",
        "",
        f"Policy `{r['plan']['policy']}` + JCAC `{r['plan']['jcac']}`, fixed H_e execution on the authored "
        f"`libero-safety` tasks. {r['episodes']} confirmatory episodes = {r['configurations']} configurations "
        f"(task, initial state) × {r['rollouts_per_configuration']} noise seeds, on `{r['plan']['split']}` initial "
        f"states disjoint from training, JCAC fitting, calibration and the development run. "
        f"Plan fingerprint `{r['lock']['plan']}`.",
        "",
        "| | this run | paper (§5.3) |",
        "|---|---|---|",
        f"| episodes | {r['episodes']} | {p['episodes']} |",
        f"| failure prevalence | {r['prevalence']:.3f} | {p['prevalence']:.3f} |",
        f"| AUROC, {r['primary_score']} (95% episode bootstrap) | {_auc(r['auroc'])} | "
        f"{p['auroc']:.3f} ({p['auroc_ci95'][0]:.3f}–{p['auroc_ci95'][1]:.3f}) |",
        f"| failure risk at half retained | {_fmt(sr.get('half_retained_risk'))} | {p['half_retained_risk']:.3f} |",
        f"| concordance within configurations (pair-weighted) | {_fmt(con.get('concordance'))} "
        f"({con.get('pairs', 0)} pairs, {con['configurations_with_both_outcomes']} configurations) | {p['concordance']:.3f} |",
        f"| event-window AUROC, frozen window {frozen} steps | {_auc(r['event_windows'][frozen]['auroc'])} | "
        f"{p['h10_auroc']:.3f} (H10; not run here) |",
        "",
        f"Success {r['success']:.3f} (Wilson 95% {r['success_wilson95'][0]:.3f}–{r['success_wilson95'][1]:.3f}); "
        f"episodes with a constraint event {r['episodes_with_event']:.3f} "
        f"(contact {r['events_by_kind']['contact']}, displaced {r['events_by_kind']['displaced']}); failure rate "
        f"with an event {_fmt(r['failure_given_event'])}, without {_fmt(r['failure_given_no_event'])}. "
        f"AUROC of the whole-episode maximum (secondary): {_auc(r['auroc_whole_episode'])}.",
        "",
        f"**Event windows** (chosen on the development run and frozen before the confirmation run: "
        f"{frozen} steps, {r['event_window']['why']}):",
        "",
        "| window (control steps) | events | valid | control windows | AUROC |",
        "|---|---|---|---|---|",
    ]
    for w, e in r["event_windows"].items():
        tag = " (frozen, primary)" if w == frozen else ""
        lines.append(f"| {w}{tag} | {e['events']} | {e['valid_events']} | {e['controls']} | {_auc(e['auroc'])} |")
    lines += ["", "| task | episodes | success | episodes with event | AUROC |", "|---|---|---|---|---|"]
    for task, t in r["per_task"].items():
        lines.append(
            f"| {task} | {t['episodes']} | {t['success']:.2f} | {t['episodes_with_event']:.2f} | {_auc(t['auroc'])} |"
        )
    if r.get("seconds"):
        s = r["seconds"]
        lines += [
            "",
            f"Wall time on this machine: development run {s['dev_run']:.0f} s, confirmation run "
            f"{s['confirmation_run']:.0f} s (this invocation; a resumed run counts only what it ran).",
        ]
    return "\n".join(lines) + "\n"


def _fmt(value) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{value:.3f}"


def plot(r: dict, rollouts: list[Rollout], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    sr = r["selective_risk"]
    ax = axes[0]
    ax.step(sr["curve_fraction"], sr["curve_risk"], where="post", label="observed")
    ax.fill_between(sr["fractions"], sr["low"], sr["high"], alpha=0.25, step="post", label="95% episode bootstrap")
    ax.axhline(sr["prevalence"], ls="--", color="k", label=f"no deferral ({sr['prevalence']:.2f})")
    ax.set(
        xlabel="retained fraction (lowest scores first)", ylabel="failure risk", title="Selective risk", ylim=(0, 1.05)
    )
    ax.legend(fontsize=8)
    ax = axes[1]
    windows = list(r["event_windows"])
    values = [r["event_windows"][w]["auroc"] for w in windows]
    for i, v in enumerate(values):
        if v.get("defined"):
            lo, hi = v["ci95"] or (v["auroc"], v["auroc"])
            ax.errorbar(
                i,
                v["auroc"],
                yerr=[[v["auroc"] - lo], [hi - v["auroc"]]],
                fmt="o",
                capsize=4,
                color="C3" if windows[i] == str(r["event_window"]["window"]) else "C0",
            )
    ax.axhline(0.5, ls=":", color="grey")
    ax.set(
        xticks=range(len(windows)),
        xticklabels=[f"{w} steps" for w in windows],
        ylim=(0, 1),
        ylabel="AUROC",
        title="Event windows vs matched controls (red: frozen)",
    )
    ax = axes[2]
    for rollout in rollouts:
        for t in rollout.events[:1]:
            s = np.asarray(rollout.decision_steps) - t
            keep = (s >= -60) & (s <= 10)
            ax.plot(s[keep], np.asarray(rollout.max_radius)[keep], color="C3", alpha=0.35, lw=1)
    ax.set(
        xlabel="control steps relative to the first event",
        ylabel="max radius of the decision",
        title="Radius before constraint events",
        yscale="log",
    )
    fig.suptitle(f"LIBERO-Safety-style study: {r['episodes']} episodes, AUROC {_auc(r['auroc'])}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
