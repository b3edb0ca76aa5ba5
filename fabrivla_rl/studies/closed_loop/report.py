"""The closed-loop coverage report: on-policy coverage, ACI against the frozen q̂, replanning against fixed H_e.

Reads the run buffers of :func:`fabrivla_rl.studies.closed_loop.run.run_closed_loop` and writes
``closed_loop_report.json``, ``.md`` and ``.png`` into the study directory. Every coverage
here is *joint* coverage of the frozen JCAC box over a decision's executed prefix against
the scripted expert's prefix from the same simulator state (found by cloning).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from fabrivla_rl.analysis.calibration_metrics import coverage_by_group, wilson_interval
from fabrivla_rl.data.tables import write_tables

DECISION_BINS = (0, 1, 5, 10, 20, 40, 10_000)
#: Context kNN-score bin edges, as multiples of the expert-state threshold (which flags 10% of expert states).
KNN_BINS = (0.5, 1.0, 2.0, 4.0)


def _coverage(covered: np.ndarray) -> dict:
    n, k = int(len(covered)), int(np.sum(covered))
    lo, hi = wilson_interval(k, n) if n else (math.nan, math.nan)
    return {"n": n, "covered": k, "coverage": k / n if n else math.nan, "wilson95": [lo, hi]}


def _bin_labels(edges) -> list[str]:
    return [
        f"≥{a}" if b >= 10_000 else (str(a) if b == a + 1 else f"{a}–{b - 1}") for a, b in zip(edges[:-1], edges[1:])
    ]


def _knn_labels() -> list[str]:
    edges = ("0", *(f"{e:g}τ" for e in KNN_BINS))
    return [f"{a}–{b}" for a, b in zip(edges[:-1], edges[1:])] + [f">{edges[-1]}"]


def _decision_bins(decision: np.ndarray) -> np.ndarray:
    return np.digitize(decision, DECISION_BINS[1:-1])


def _expert_state_coverage(plan, lock: dict) -> dict:
    """The expert-state coverage of the same calibration: clean (JCAC study), static conditions (stress study)."""
    out = {}
    if plan.calibration_report and Path(plan.calibration_report).exists():
        jcac = json.loads(Path(plan.calibration_report).read_text())["methods"]["JCAC"]
        out["nominal"] = {
            "coverage": jcac["coverage"],
            "wilson95": jcac["coverage_wilson95"],
            "source": plan.calibration_report,
        }
    if plan.stress_report and Path(plan.stress_report).exists():
        stress = json.loads(Path(plan.stress_report).read_text())
        if stress["fingerprints"]["calibration"] == lock["calibration"]:
            for condition, row in stress["conditions"].items():
                cov = row.get("coverage") or {}
                if cov.get("applies") and condition != "nominal":
                    out[condition] = {
                        "coverage": cov["coverage"],
                        "wilson95": cov["wilson95"],
                        "source": plan.stress_report,
                    }
    return out


def _aci(
    stream: np.ndarray,
    sigma_mean: np.ndarray,
    calibration: np.ndarray,
    q_hat: float,
    alpha: float,
    gamma: float,
    tracking_lr: float,
) -> dict:
    """ACI (Gibbs & Candès) and quantile tracking on one stream of on-policy scores, against the frozen q̂."""
    from fabrivla_rl.policies.jcac.online import AdaptiveConformal, QuantileTracker

    if not len(stream):
        return {"decisions": 0}
    aci = AdaptiveConformal(calibration, alpha=alpha, gamma=gamma)
    out = aci.run(stream)
    q = out["q"]
    finite = np.isfinite(q)
    frozen = stream <= q_hat
    tracker = QuantileTracker(q_hat, alpha=alpha, lr=tracking_lr)
    tracked = tracker.run(stream)
    return {
        "decisions": int(len(stream)),
        "gamma": gamma,
        "tracking_lr": tracking_lr,
        "aci_coverage": out["coverage"],
        "bound": aci.bound(len(stream)),
        "frozen_coverage": float(frozen.mean()),
        "aci_mean_radius_finite": float(np.mean(q[finite] * sigma_mean[finite])) if finite.any() else math.inf,
        "aci_unbounded_share": float((~finite).mean()),
        "frozen_mean_radius": float(q_hat * sigma_mean.mean()),
        "tracking_coverage": tracked["coverage"],
        "tracking_bound": tracker.bound(len(stream), float(max(stream.max(), q_hat))),
        "tracking_mean_radius": float(np.mean(tracked["q"] * sigma_mean)),
        "tracking_final_multiplier": float(tracked["q"][-1]),
        "score_quantiles": {str(p): float(np.quantile(stream, p)) for p in (0.5, 0.9)},
        # the curves of the figure, rounded (they are plotted, not recomputed from)
        "running_aci": _rounded(out["running_coverage"]),
        "running_frozen": _rounded(np.cumsum(frozen) / np.arange(1, len(frozen) + 1)),
        "running_tracking": _rounded(tracked["running_coverage"]),
        "aci_multiplier": [round(float(v), 4) if np.isfinite(v) else None for v in q],
        "tracking_multiplier": _rounded(tracked["q"]),
    }


def _rounded(values) -> list[float]:
    return np.round(np.asarray(values, dtype=float), 4).tolist()


def _outside_by_dim(frame, q_hat: float) -> list[float]:
    """Per action dimension: the share of decisions whose reference leaves the box in that dimension."""
    if not len(frame):
        return []
    ref, prefix, sigma = (np.stack(frame[c].to_numpy()) for c in ("reference", "prefix", "sigma"))
    steps = frame["executed_steps"].to_numpy()
    ratio = np.abs(ref - prefix) / sigma  # (N, H_e, d)
    ratio[np.arange(ratio.shape[1])[None, :] >= steps[:, None]] = 0.0  # steps that did not run
    return (np.nan_to_num(ratio, nan=0.0).max(1) > q_hat).mean(0).tolist()


def _paired(fixed, other) -> dict:
    """Episodes of both rules on the same (task, seed, condition): who succeeded where the other did not."""
    from fabrivla_rl.analysis.paired import paired_success

    return paired_success(fixed, other)


def _replanning(plan, thresholds: dict, timing: dict, n_exec: int, q_hat: float) -> dict:
    from fabrivla_rl.data import RunBuffer

    out, fixed_episodes = {}, None
    for name, quantile, conditions in plan.rules():
        root = Path(plan.out) / "runs" / name
        buffer = RunBuffer(root)
        episodes, decisions = buffer.episodes_frame(), buffer.decisions_frame()
        episodes["success"] = episodes["success"].astype(bool)
        if quantile is None:
            fixed_episodes = episodes
        t = timing.get(name, {})
        rule = {
            "quantile": quantile,
            "threshold": None if quantile is None else thresholds[quantile],
            "wall_s_per_episode": t["seconds"] / t["episodes"] if t.get("episodes") else None,
            "conditions": {},
        }
        for condition in conditions:
            ep = episodes[episodes["condition"] == condition]
            dec = decisions[decisions["condition"] == condition]
            wins = int(ep["success"].sum())
            lo, hi = wilson_interval(wins, len(ep))
            scores = dec["score"].to_numpy(dtype=float)
            row = {
                "episodes": int(len(ep)),
                "successes": wins,
                "success": wins / len(ep),
                "success_wilson95": [lo, hi],
                "decisions_per_episode": float(ep["decisions"].mean()),
                "steps_per_episode": float(ep["length"].mean()),
                "triggered": None if quantile is None else float((dec["max_radius"] > thresholds[quantile]).mean()),
                "policy_s_per_episode": float(dec.groupby("item")["latency_s"].sum().mean()),
                "coverage_executed": _coverage(scores[np.isfinite(scores)] <= q_hat),
            }
            if quantile is not None:
                row["paired_vs_fixed"] = _paired(fixed_episodes[fixed_episodes["condition"] == condition], ep)
            rule["conditions"][condition] = row
        out[name] = rule
    return out


def closed_loop_report(
    plan, lock: dict, thresholds: dict, calibration_scores: np.ndarray, timing: dict, seconds: float | None = None
) -> dict:
    """Write ``closed_loop_report.json``, ``.md`` and ``.png`` into ``plan.out``; return the report."""
    from fabrivla_rl.data import RunBuffer
    from fabrivla_rl.policies.jcac import Calibration

    out = Path(plan.out)
    calibration = Calibration.load(plan.jcac)
    q_hat, alpha = calibration.q_hat, float(calibration.alpha)
    fixed = RunBuffer(out / "runs" / "fixed-h5")
    frame = fixed.decisions_frame()
    outcome = fixed.episodes_frame()[["item", "success"]].rename(columns={"success": "episode_success"})
    frame = frame.merge(outcome, on="item").sort_values(["item", "decision"]).reset_index(drop=True)
    frame = frame[np.isfinite(frame["score"].to_numpy(dtype=float))].reset_index(drop=True)
    frame["covered"] = frame["score"].to_numpy(dtype=float) <= q_hat
    frame["decision_bin"] = _decision_bins(frame["decision"].to_numpy())
    sigma_mean = np.stack(frame["sigma"].to_numpy()).reshape(len(frame), -1).mean(1)
    context = None
    if plan.context_monitor and Path(plan.context_monitor).exists():
        from fabrivla_rl.policies.context_shift import ContextShiftMonitor

        monitor = ContextShiftMonitor.load(plan.context_monitor)
        frame["knn"] = monitor.score(np.stack(frame["context"].to_numpy()))
        edges = monitor.threshold * np.array(KNN_BINS)  # in units of the expert-state threshold
        frame["knn_bin"] = np.digitize(frame["knn"], edges)
        context = {"threshold": monitor.threshold, "bin_edges": edges.tolist()}
    expert = _expert_state_coverage(plan, lock)
    conditions = {}
    for condition in plan.conditions:
        f = frame[frame["condition"] == condition]
        covered = f["covered"].to_numpy()
        won = f["episode_success"].to_numpy(dtype=bool)
        row = {
            "on_policy": _coverage(covered),
            "expert_states": expert.get(condition),
            "by_outcome": {"success": _coverage(covered[won]), "failure": _coverage(covered[~won])},
            "outside_by_dim": _outside_by_dim(f, q_hat),
            "by_decision": {
                label: _coverage(covered[f["decision_bin"].to_numpy() == i])
                for i, label in enumerate(_bin_labels(DECISION_BINS))
            },
            "per_task": coverage_by_group(covered, f["task"].to_numpy(), 1 - alpha),
            "aci": _aci(
                f["score"].to_numpy(dtype=float),
                sigma_mean[f.index.to_numpy()],
                calibration_scores,
                q_hat,
                alpha,
                plan.aci_gamma,
                plan.tracking_lr,
            ),
        }
        if context:
            knn = f["knn"].to_numpy()
            bins = f["knn_bin"].to_numpy()
            row["by_context"] = {label: _coverage(covered[bins == i]) for i, label in enumerate(_knn_labels())}
            row["flagged"] = {
                "share": float((knn > context["threshold"]).mean()),
                "coverage_flagged": _coverage(covered[knn > context["threshold"]]),
                "coverage_unflagged": _coverage(covered[knn <= context["threshold"]]),
            }
        conditions[condition] = row
    n_exec = int(np.stack(frame["prefix"].to_numpy()).shape[1])
    report = {
        "plan": plan.to_dict(),
        "fingerprints": lock,
        "q_hat": q_hat,
        "alpha": alpha,
        "calibration_n": int(len(calibration_scores)),
        "thresholds": {str(k): v for k, v in thresholds.items()},
        "context": context,
        "conditions": conditions,
        "replanning": _replanning(plan, thresholds, timing, n_exec, q_hat),
        "n_exec": n_exec,
        "timing": timing,
        "seconds": seconds,
    }
    (out / "closed_loop_report.json").write_text(json.dumps(report, indent=1))
    write_tables(out)  # the compact tables it is computed from, beside it
    (out / "closed_loop_report.md").write_text(to_markdown(report))
    plot(report, out / "closed_loop_report.png")
    return report


def _cov_cell(c: dict | None) -> str:
    if not c or not c.get("n", 1):
        return "—"
    lo, hi = c["wilson95"]
    n = f", n={c['n']}" if "n" in c else ""
    return f"{c['coverage']:.3f} ({lo:.3f}–{hi:.3f}{n})"


def to_markdown(report: dict) -> str:
    from fabrivla_rl.envs.conditions import perturbs_dynamics

    plan, fp = report["plan"], report["fingerprints"]
    lines = [
        f"## Closed-loop coverage: {plan['tasks']} × {plan['episodes']} episodes per condition "
        f"({plan['split']} split, episodes {plan['first_episode']}–{plan['first_episode'] + plan['episodes'] - 1})",
        "",
        f"Policy `{plan['policy']}` ({fp['policy']}), JCAC `{plan['jcac']}` ({fp['calibration']}; q̂ = "
        f"{report['q_hat']:.4f}, α = {report['alpha']}), plan {fp['plan']}. On-policy reference A*: the scripted "
        "expert's commanded prefix (clipped to the action box) from the very simulator state of each decision, "
        "found by cloning the simulator and every transform, running the expert H_e control steps under the "
        "same condition, and restoring (a displacement scheduled inside that look-ahead happens in it, as it "
        "would if the expert took over there). Coverage: the whole executed prefix inside the frozen joint box.",
        "",
        "### On-policy coverage of the frozen set (fixed H_e)",
        "",
        "| condition | on-policy coverage (95% Wilson) | at expert states, same calibration | in successful / "
        "failed episodes | by decision index: " + " / ".join(_bin_labels(DECISION_BINS)) + " |",
        "|---|---|---|---|---|",
    ]
    for name, r in report["conditions"].items():
        by = " / ".join("—" if not c["n"] else f"{c['coverage']:.2f}" for c in r["by_decision"].values())
        expert = r["expert_states"]
        expert_cell = (
            _cov_cell(expert)
            if expert
            else ("the clean one applies (dynamics change)" if perturbs_dynamics(name) else "not measured")
        )
        outcome = " / ".join(
            "—" if not c["n"] else f"{c['coverage']:.2f} (n={c['n']})" for c in r["by_outcome"].values()
        )
        lines.append(f"| `{name}` | {_cov_cell(r['on_policy'])} | {expert_cell} | {outcome} | {by} |")
    lines += [
        "",
        "Where the reference leaves the box: share of decisions outside it in each action dimension "
        "(MT50: x, y, z, gripper).",
        "",
        "| condition | "
        + " | ".join(f"dim {i}" for i in range(len(next(iter(report["conditions"].values()))["outside_by_dim"])))
        + " |",
        "|---|" + "---|" * len(next(iter(report["conditions"].values()))["outside_by_dim"]),
    ]
    for name, r in report["conditions"].items():
        lines.append(f"| `{name}` | " + " | ".join(f"{v:.0%}" for v in r["outside_by_dim"]) + " |")
    if report["context"]:
        ctx = report["context"]
        lines += [
            "",
            "### Coverage by distance from the expert-state distribution",
            "",
            "Context kNN score (mean cosine distance to the 5 nearest scale-fit contexts; expert-state "
            f"threshold τ = {ctx['threshold']:.4f} flags 10% of exchangeable expert-state decisions); bins in units "
            f"of τ: " + " / ".join(_knn_labels()) + ".",
            "",
            "| condition | flagged (> τ) | coverage flagged / not | coverage by bin: "
            + " / ".join(_knn_labels())
            + " |",
            "|---|---|---|---|",
        ]
        for name, r in report["conditions"].items():
            fl = r["flagged"]
            by = " / ".join("—" if not c["n"] else f"{c['coverage']:.2f}" for c in r["by_context"].values())
            pair = " / ".join(
                "—" if not c["n"] else f"{c['coverage']:.2f}"
                for c in (fl["coverage_flagged"], fl["coverage_unflagged"])
            )
            lines.append(f"| `{name}` | {fl['share']:.1%} | {pair} | {by} |")
    tasks = list(next(iter(report["conditions"].values()))["per_task"])
    lines += [
        "",
        "### Per task (on-policy coverage; ↓: Wilson interval below the target)",
        "",
        "| task | " + " | ".join(f"`{c}`" for c in report["conditions"]) + " |",
        "|---|" + "---|" * len(report["conditions"]),
    ]
    for task in tasks:
        cells = []
        for r in report["conditions"].values():
            c = r["per_task"].get(task)
            cells.append("—" if not c else f"{c['coverage']:.2f}{' ↓' if c['below_target'] else ''} (n={c['n']})")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "### Online conformal against the frozen q̂",
        "",
        "Each condition's on-policy scores in plan order (episode by episode, task-major) stream through two "
        f"online updates of the radius multiplier: **ACI** (Gibbs & Candès 2021; γ = {plan['aci_gamma']}), which "
        "adapts the level it asks of the calibration scores and is unbounded (an infinite box) whenever it asks "
        "beyond the largest of them, and **quantile tracking** (Angelopoulos, Candès & Tibshirani 2023; "
        f"q_(t+1) = q_t + η(err_t − α), η = {plan.get('tracking_lr', 0.5)}, from q̂), which updates the multiplier "
        "itself and stays finite (a post-hoc addition, outside the study's lock: added once the first on-policy "
        "scores lay beyond every calibration score). **Both guarantees are on the long-run average coverage of "
        "the stream**, for any sequence — ACI: |long-run miscoverage − α| ≤ (max(α, 1−α) + γ)/(γT); tracking: ≤ "
        "(B + η)/(ηT) for scores in [0, B] (B: the stream's largest score) — **not conditional** on a task, a "
        "decision index or a time window.",
        "",
        "| condition | T | frozen q̂: coverage / mean radius | ACI: coverage (bound) / unbounded steps / mean "
        "radius of the bounded | tracking: coverage (bound) / mean radius / final multiplier | on-policy score "
        f"median / P90 (q̂ = {report['q_hat']:.2f}) |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in report["conditions"].items():
        a = r["aci"]
        if not a.get("decisions"):
            continue
        sq = a["score_quantiles"]
        lines.append(
            f"| `{name}` | {a['decisions']} | {a['frozen_coverage']:.3f} / {a['frozen_mean_radius']:.3f} | "
            f"{a['aci_coverage']:.3f} (±{a['bound']:.3f}) / {a['aci_unbounded_share']:.0%} / "
            f"{a['aci_mean_radius_finite']:.3f} | {a['tracking_coverage']:.3f} (±{a['tracking_bound']:.3f}) / "
            f"{a['tracking_mean_radius']:.3f} / {a['tracking_final_multiplier']:.1f} | "
            f"{sq['0.5']:.1f} / {sq['0.9']:.1f} |"
        )
    rep = report["replanning"]
    thr = ", ".join(f"q{float(q):g} = {v:.3f}" for q, v in report["thresholds"].items())
    lines += [
        "",
        "### Radius-triggered replanning against fixed H_e",
        "",
        f"Rule: when a decision's largest JCAC radius exceeds the threshold, run only {plan['replan_steps']} of "
        f"its {report['n_exec']} actions, then query again. Thresholds frozen on a separate clean development run "
        f"({plan['dev_episodes']} episodes per task, episodes {plan['dev_first_episode']}–"
        f"{plan['dev_first_episode'] + plan['dev_episodes'] - 1}) as quantiles of its decision max radius: {thr}. "
        "Same plan items and seeds for every rule. Coverage of a shortened prefix is scored on the steps "
        "executed (fewer steps are easier to cover than the H_e the set was calibrated for). Paired: episodes "
        "the rule won / lost against fixed H_e on the same seed, two-sided sign test.",
        "",
        "| rule | condition | success (95% Wilson) | decisions / episode | steps / episode | decisions over the threshold | policy s / "
        "episode | coverage (executed) | paired won / lost (p) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, rule in rep.items():
        for condition, r in rule["conditions"].items():
            lo, hi = r["success_wilson95"]
            pair = r.get("paired_vs_fixed")
            pair_cell = "—" if not pair else f"{pair['gained']} / {pair['lost']} ({pair['sign_test_p']:.2f})"
            lines.append(
                f"| {name} | `{condition}` | {r['success']:.3f} ({lo:.2f}–{hi:.2f}), {r['successes']}/"
                f"{r['episodes']} | {r['decisions_per_episode']:.1f} | {r['steps_per_episode']:.0f} | "
                f"{'—' if r['triggered'] is None else format(r['triggered'], '.0%')} | "
                f"{r['policy_s_per_episode']:.2f} | "
                f"{r['coverage_executed']['coverage']:.3f} | {pair_cell} |"
            )
    walls = ", ".join(f"{n} {r['wall_s_per_episode']:.1f} s" for n, r in rep.items() if r["wall_s_per_episode"])
    if walls:
        lines += [
            "",
            f"Wall time per episode (whole run, {plan['workers']} worker(s), all its conditions): {walls}. "
            "Shortened prefixes cost decisions, not steps: each decision is one query and one render.",
        ]
    runs = sum(r.get("seconds", 0.0) for r in report.get("timing", {}).values())
    if runs:
        lines.append(
            f"\nCollection time of the rule runs on this machine: {runs / 60:.1f} min (development run not included)."
        )
    return "\n".join(lines) + "\n"


def plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    target = 1 - report["alpha"]
    conditions = report["conditions"]
    fig, axes = plt.subplots(2, 3, figsize=(18, 9))
    ax = axes[0, 0]
    labels = _bin_labels(DECISION_BINS)
    for name, r in conditions.items():
        ys = [c["coverage"] if c["n"] else np.nan for c in r["by_decision"].values()]
        ax.plot(range(len(labels)), ys, marker="o", label=name)
    ax.axhline(target, color="grey", ls="--", lw=0.8)
    ax.set(
        xticks=range(len(labels)),
        ylim=(0, 1.02),
        xlabel="decision index in the episode",
        ylabel="joint coverage",
        title="On-policy coverage of the frozen JCAC set vs decision index",
    )
    ax.set_xticklabels(labels)
    ax.legend(fontsize=7)
    ax = axes[0, 1]
    if report["context"]:
        for name, r in conditions.items():
            ys = [c["coverage"] if c["n"] else np.nan for c in r["by_context"].values()]
            ax.plot(range(len(ys)), ys, marker="o", label=name)
        ax.set(xticks=range(len(_knn_labels())), xlabel="context kNN score (τ: expert-state threshold)")
        ax.set_xticklabels(_knn_labels())
    ax.axhline(target, color="grey", ls="--", lw=0.8)
    ax.set(ylim=(0, 1.02), ylabel="joint coverage", title="Coverage vs distance from the expert-state distribution")
    ax = axes[0, 2]
    dims = len(next(iter(conditions.values()))["outside_by_dim"])
    width = 0.8 / max(len(conditions), 1)
    for i, (name, r) in enumerate(conditions.items()):
        ax.bar(np.arange(dims) + i * width, r["outside_by_dim"], width, label=name)
    ax.set(
        xticks=np.arange(dims) + 0.4 - width / 2,
        ylim=(0, 1),
        ylabel="share of decisions outside the box",
        title="Which action dimension leaves the box",
    )
    ax.set_xticklabels([f"dim {i}" for i in range(dims)])
    ax.legend(fontsize=7)
    ax = axes[1, 0]
    for i, (name, r) in enumerate(conditions.items()):
        a = r["aci"]
        if not a.get("decisions"):
            continue
        ax.plot(a["running_aci"], color=f"C{i}", lw=1.2, label=f"{name}: ACI")
        ax.plot(a["running_tracking"], color=f"C{i}", lw=1.0, ls="--")
        ax.plot(a["running_frozen"], color=f"C{i}", lw=0.8, ls=":")
    ax.axhline(target, color="grey", ls="--", lw=0.8)
    ax.set(
        ylim=(0, 1.02),
        xlabel="decisions in the stream",
        ylabel="running coverage",
        title="Running coverage: ACI (solid), quantile tracking (dashed), frozen q̂ (dotted)",
    )
    ax.legend(fontsize=6)
    ax = axes[1, 1]
    for i, (name, r) in enumerate(conditions.items()):
        a = r["aci"]
        if a.get("decisions"):
            ax.plot(a["tracking_multiplier"], color=f"C{i}", lw=1.0, label=name)
    ax.axhline(report["q_hat"], color="black", ls=":", lw=1, label="frozen q̂")
    ax.set(
        yscale="log",
        xlabel="decisions in the stream",
        ylabel="radius multiplier q_t",
        title="Quantile-tracking multiplier vs the frozen q̂",
    )
    ax.legend(fontsize=7)
    ax = axes[1, 2]
    rules = report["replanning"]
    for i, condition in enumerate(report["plan"]["conditions"]):
        pts = sorted(
            (r["conditions"][condition]["decisions_per_episode"], r["conditions"][condition]["success"], name)
            for name, r in rules.items()
            if condition in r["conditions"]
        )
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", color=f"C{i}", label=condition)
        for x, y, name in pts:
            ax.annotate(name.replace("replan-", ""), (x, y), fontsize=6, xytext=(3, 3), textcoords="offset points")
    ax.set(
        xscale="log",
        xlabel="decisions per episode (log)",
        ylabel="success rate",
        ylim=(-0.02, 1.02),
        title="Replanning vs fixed H_e: success vs decisions per episode",
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
