"""The on-policy JCAC report: where each set's guarantee holds, what the on-policy one costs and buys.

Reads the run buffers of :func:`fabrivla_rl.studies.on_policy.run.run_on_policy` and writes
``on_policy_report.json``, ``.md`` and ``.png`` into the study directory. Per condition and set
(expert-state q̂; the condition's on-policy q̂; the clean on-policy q̂ under a perturbation):

* coverage (Wilson) of the population the on-policy guarantee is about (held-out test
  episodes, the decision at D given the episode runs there) and of every decision of the
  ranking episodes, by decision index and per task; mean radius, against the action range,
  and the share of vacuous boxes (containing the whole action box);
* ACI started from each set's calibration scores, on the test stream;
* failure ranking (ranking episodes, run to their end): the raw episode max radius and the
  task-comparable risk (:meth:`~fabrivla_rl.policies.jcac.conformal.Calibration.risk`), AUROC
  pooled over tasks with bootstrap CIs and the paired-bootstrap CI of the difference.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from fabrivla_rl.analysis.calibration_metrics import wilson_interval
from fabrivla_rl.data.tables import write_tables
from fabrivla_rl.studies.on_policy.plan import run_path
from fabrivla_rl.studies.table_cells import auroc_cell, difference_cell

DECISION_BINS = (0, 1, 5, 10, 20, 40, 10_000)
PAPER = {
    "coverage": "88.80% (86.3–90.9) at expert states, MT50",
    "mean_radius": 0.48,
    "failure_auroc": "0.664 (0.577–0.745), clean",
}


def _coverage(covered) -> dict:
    covered = np.asarray(covered, dtype=bool)
    n, k = int(len(covered)), int(covered.sum())
    lo, hi = wilson_interval(k, n) if n else (math.nan, math.nan)
    return {"n": n, "covered": k, "coverage": k / n if n else math.nan, "wilson95": [lo, hi]}


def _bin_labels() -> list[str]:
    edges = DECISION_BINS
    return [
        f"≥{a}" if b >= 10_000 else (str(a) if b == a + 1 else f"{a}–{b - 1}") for a, b in zip(edges[:-1], edges[1:])
    ]


def action_box(suite) -> tuple[np.ndarray, np.ndarray]:
    """The suite's action box (low, high), read from one of its envs."""
    from fabrivla_rl import keys
    from fabrivla_rl.envs.factory import make_control_env

    env = make_control_env(suite, suite.tasks[0], cameras=(), image_size=(8, 8))
    try:
        space = env.full_action_spec[keys.ACTION_KEY].space
        return space.low.double().numpy(), space.high.double().numpy()
    finally:
        env.close()


REFIT = "on-policy, refit head"
TASK_ONLY = "task_only"  # the episode's task's typical calibration radius: the task's identity alone


class _Rows:
    """The columns of decision rows the report reads, as NumPy arrays (``table``: the rows, as given)."""

    def __init__(self, table):
        self.table = table
        self.score = table["score"].double().numpy()
        self.sigma = table["sigma"].double().numpy()
        self.prefix = table["prefix"].double().numpy()
        self.task_index = table["task_index"].numpy()
        self.decision = table["decision"].numpy()
        self.item = table["item"].numpy()
        order = np.lexsort((self.decision, self.item))  # plan order: episode by episode
        for name in ("score", "sigma", "prefix", "task_index", "decision", "item"):
            setattr(self, name, getattr(self, name)[order])

    def __len__(self) -> int:
        return len(self.score)

    @property
    def max_sigma(self) -> np.ndarray:
        return self.sigma.reshape(len(self), -1).max(1)


def _set_rows(rows: _Rows, q_hat: float, box, tasks) -> dict:
    """Coverage, radius and vacuous share of one q̂ on ``rows``."""
    low, high = box
    radius = q_hat * rows.sigma
    spans = ((rows.prefix - radius <= low) & (rows.prefix + radius >= high)).reshape(len(rows), -1)
    vacuous = spans.all(1)  # the box contains the whole action box
    half_range = float(np.mean((high - low) / 2))
    out = _coverage(rows.score <= q_hat)
    out |= {
        "mean_radius": float(radius.mean()) if len(rows) else math.nan,
        "mean_radius_over_half_range": float(radius.mean()) / half_range if len(rows) else math.nan,
        "vacuous_share": float(vacuous.mean()) if len(rows) else math.nan,
        "spanning_entry_share": float(spans.mean()) if len(rows) else math.nan,  # entries spanning their range
        "per_task": {
            tasks[t]: _coverage(rows.score[rows.task_index == t] <= q_hat) for t in np.unique(rows.task_index)
        },
    }
    return out


def _by_decision(rows: _Rows, q_hat: float) -> list[dict]:
    bins = np.digitize(rows.decision, DECISION_BINS[1:-1])
    return [_coverage(rows.score[bins == b] <= q_hat) for b in range(len(DECISION_BINS) - 1)]


def _aci(calibration_scores: np.ndarray, rows: _Rows, alpha: float, gamma: float) -> dict:
    from fabrivla_rl.policies.jcac.online import AdaptiveConformal

    aci = AdaptiveConformal(calibration_scores, alpha=alpha, gamma=gamma)
    out = aci.run(rows.score)
    q = out["q"]
    bounded = np.isfinite(q)
    radius = q[bounded] * rows.sigma.reshape(len(rows), -1).mean(1)[bounded]
    return {
        "T": len(rows),
        "coverage": out["coverage"],
        "bound": aci.bound(len(rows)) if len(rows) else math.nan,
        "unbounded_share": float(1 - bounded.mean()) if len(rows) else math.nan,
        "mean_radius_bounded": float(radius.mean()) if bounded.any() else None,
    }


def episode_scores(table, episodes, sets: dict) -> dict:
    """Per episode (errored ones left out): failed, task, raw max radius and each set's comparable risk.

    ``table``: the episodes' decision rows (with ``sigma`` and ``max_radius``); ``sets``: name ->
    a calibration with per-task references sharing the run's scale head.
    """
    rows = _Rows(table)
    raw_radius = table["max_radius"].double().numpy()[np.lexsort((table["decision"].numpy(), table["item"].numpy()))]
    by_item = {int(e.item): e for e in episodes if not e.failed}
    # the task alone (its typical calibration radius, no episode information): how much of the raw
    # radius's pooled AUROC is which task the episode belongs to
    typical = next((art for art in sets.values() if art.task_max_sigma), None)
    out = {"failed": [], "task": [], "raw_max_radius": [], **{f"risk:{name}": [] for name in sets}}
    if typical is not None:
        out[TASK_ONLY] = []
    for item in sorted(by_item):
        m = rows.item == item
        if not m.any():
            continue
        task = by_item[item].task
        max_sigma = rows.max_sigma[m]
        out["failed"].append(not by_item[item].success)
        out["task"].append(task)
        out["raw_max_radius"].append(float(raw_radius[m].max()))
        for name, art in sets.items():
            out[f"risk:{name}"].append(max(art.risk(task, float(s)) for s in max_sigma))
        if typical is not None:
            out[TASK_ONLY].append(typical.typical_radius(task))
    return out


def ranking(scores: dict, n_boot: int, seed: int) -> dict:
    """Pooled failure AUROC (bootstrap CI) of the raw radius and each comparable risk, and their paired difference."""
    from fabrivla_rl.analysis.failure_ranking import failure_auroc, paired_auroc_difference, within_task_concordance

    failed = np.asarray(scores["failed"], dtype=bool)
    out = {"episodes": int(len(failed)), "failures": int(failed.sum()), "scores": {}}
    raw = np.asarray(scores["raw_max_radius"], dtype=float)
    for name in [k for k in scores if k in ("raw_max_radius", TASK_ONLY) or k.startswith("risk:")]:
        values = np.nan_to_num(np.asarray(scores[name], dtype=float), nan=-1.0)
        out["scores"][name] = {
            "auroc": failure_auroc(values, failed, n_boot=n_boot, seed=seed),
            "within_task": within_task_concordance(values, failed, scores["task"])["concordance"],
        }
        if name != "raw_max_radius":
            out["scores"][name]["minus_raw"] = paired_auroc_difference(raw, values, failed, n_boot=n_boot, seed=seed)
    return out


def run_ranking(run_dir, sets: dict, *, n_boot: int = 2000, seed: int = 0, condition: str | None = None) -> dict:
    """:func:`ranking` of the episodes of a run buffer (optionally of one condition)."""
    from fabrivla_rl.data import RunBuffer

    run = RunBuffer(run_dir)
    table = run.decisions()
    episodes = [e for e in run.episode_rows() if condition is None or e.condition == condition]
    return ranking(episode_scores(table, episodes, sets), n_boot, seed)


def _replanning(plan, rules: dict, timing: dict) -> dict:
    """Each replanning rule against fixed H_e (the clean ranking run) on the same items and seeds."""
    from fabrivla_rl.analysis.paired import paired_success
    from fabrivla_rl.data import RunBuffer

    out, fixed = {}, None
    for name in ["fixed", *rules]:
        run = "ranking" if name == "fixed" else name
        buffer = RunBuffer(run_path(plan, "nominal", run))
        episodes, decisions = buffer.episodes_frame(), buffer.decisions_frame()
        if name == "fixed" and plan.replan_episodes:  # the same items as the rules ran
            kept = episodes["episode"] < plan.first_episode + plan.replan_episodes
            episodes, decisions = episodes[kept], decisions[decisions["item"].isin(episodes.loc[kept, "item"])]
        episodes["success"] = episodes["success"].astype(bool)
        wins = int(episodes["success"].sum())
        lo, hi = wilson_interval(wins, len(episodes))
        t = timing.get(f"nominal/{run}", {})
        out[name] = {
            "trigger": "fixed H_e" if name == "fixed" else rules[name]["trigger"],
            "episodes": int(len(episodes)),
            "successes": wins,
            "success_wilson95": [lo, hi],
            "decisions_per_episode": float(episodes["decisions"].mean()),
            "short_prefixes": float((decisions["executed_steps"] < plan_n_exec(decisions)).mean()),
            # latency_s is the batch's; each row carries it: the per-episode sum over its decisions
            "policy_s_per_episode": float(decisions.groupby("item")["latency_s"].sum().mean()),
            "wall_s_per_episode": t["seconds"] / t["episodes"] if t.get("episodes") else None,
        }
        if fixed is None:
            fixed = episodes
        else:
            out[name]["paired_vs_fixed"] = paired_success(fixed, episodes)
    return out


def plan_n_exec(decisions) -> int:
    """H_e of a run's decisions (the prefix length a decision runs when nothing cuts it short)."""
    return int(decisions["executed_steps"].max())


def on_policy_report(
    plan,
    lock: dict,
    artifacts: dict,
    expert_scores,
    timing: dict,
    seconds: float,
    replanning: dict | None = None,
    refit: dict | None = None,
) -> dict:
    """Compute, write (JSON, Markdown, PNG) and return the report."""
    from fabrivla_rl.artifacts import resolve
    from fabrivla_rl.data import RunBuffer
    from fabrivla_rl.envs.suite import get_suite
    from fabrivla_rl.policies.jcac.conformal import Calibration
    from fabrivla_rl.policies.jcac.on_policy import drawn_rows

    out = Path(plan.out)
    expert = Calibration.load(resolve(plan.jcac))
    alpha = float(expert.alpha)
    ranking_suite = None
    refit_head = None
    if refit:
        from fabrivla_rl.policies.jcac import load_head

        refit_head = load_head(Path(next(iter(refit.values())).head))[0]
    report = {
        "plan": plan.to_dict(),
        "fingerprints": lock,
        "alpha": alpha,
        "window": plan.window,
        "population": artifacts[plan.conditions[0]].decision_law,
        "expert_state": {"q_hat": expert.q_hat, "n": expert.n, "label": expert.label()},
        "conditions": {},
        "timing": timing,
        "seconds": seconds,
        "paper": PAPER,
    }
    for condition in plan.conditions:
        test_buffer = RunBuffer(run_path(plan, condition, "test"))
        suite = get_suite(test_buffer.plan().suite) if ranking_suite is None else ranking_suite
        if ranking_suite is None:
            ranking_suite, box = suite, action_box(suite)
        tasks = list(suite.tasks)
        test = _Rows(drawn_rows(test_buffer.decisions(), plan.window))
        ranking_buffer = RunBuffer(run_path(plan, condition, "ranking"))
        ranking_table = ranking_buffer.decisions()
        everywhere = ranking_table[np.isfinite(ranking_table["score"].numpy())]
        all_rows = _Rows(everywhere)
        calibration_rows = _Rows(
            drawn_rows(RunBuffer(run_path(plan, condition, "calibration")).decisions(), plan.window)
        )
        sets = {"expert-state": expert, "on-policy": artifacts[condition]}
        cal_scores = {"expert-state": np.asarray(expert_scores), "on-policy": calibration_rows.score}
        if condition != "nominal" and "nominal" in artifacts:
            sets["on-policy (clean)"] = artifacts["nominal"]
            clean_cal = _Rows(drawn_rows(RunBuffer(run_path(plan, "nominal", "calibration")).decisions(), plan.window))
            cal_scores["on-policy (clean)"] = clean_cal.score
        rows = {name: (test, all_rows) for name in sets}
        if refit_head is not None and condition in refit:
            from fabrivla_rl.policies.jcac.on_policy import rescored

            name = REFIT
            sets[name] = refit[condition]
            rows[name] = (_Rows(rescored(test.table, refit_head)), _Rows(rescored(everywhere, refit_head)))
            cal_scores[name] = _Rows(rescored(calibration_rows.table, refit_head)).score
        row = {
            "calibration_decisions": len(calibration_rows),
            "calibration_episodes": plan.size(condition, "calibration") * len(suite.resolve_tasks(plan.tasks)),
            "test_decisions": len(test),
            "test_episodes": plan.size(condition, "test") * len(suite.resolve_tasks(plan.tasks)),
            "ranking_decisions": len(all_rows),
            "sets": {},
        }
        for name, art in sets.items():
            test_rows, every = rows[name]
            row["sets"][name] = {
                "q_hat": art.q_hat,
                "label": art.label() + (" (the refit scale head)" if name == REFIT else ""),
                "population": _set_rows(test_rows, art.q_hat, box, tasks),
                "all_decisions": _set_rows(every, art.q_hat, box, tasks),
                "by_decision": _by_decision(every, art.q_hat),
                "aci": _aci(cal_scores[name], test_rows, alpha, plan.aci_gamma),
            }
        episodes = ranking_buffer.episode_rows()
        row["success"] = _coverage([e.success for e in episodes if not e.failed])
        shared = {k: v for k, v in sets.items() if k != REFIT}
        row["ranking"] = ranking(episode_scores(ranking_table, episodes, shared), plan.n_boot, plan.seed)
        if REFIT in sets:  # its own radii: the refit head's σ times its q̂
            table = rescored(ranking_table, refit_head)
            table["max_radius"] = sets[REFIT].q_hat * table["sigma"].flatten(1).amax(1)
            row["ranking_refit"] = ranking(
                episode_scores(table, episodes, {REFIT: sets[REFIT]}), plan.n_boot, plan.seed
            )
        report["conditions"][condition] = row
    report["decision_bins"] = _bin_labels()
    if replanning:
        report["replanning"] = _replanning(plan, replanning, timing)
    (out / "on_policy_report.json").write_text(json.dumps(report, indent=2, default=_jsonable))
    write_tables(out)  # the compact tables it is computed from, beside it
    (out / "on_policy_report.md").write_text(to_markdown(report))
    plot(report, out / "on_policy_report.png")
    return report


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    raise TypeError(f"{type(x).__name__} is not JSON serialisable")


def _cov(c: dict) -> str:
    if not c["n"]:
        return "—"
    lo, hi = c["wilson95"]
    return f"{c['coverage']:.3f} ({lo:.3f}–{hi:.3f}, n={c['n']})"


def to_markdown(report: dict) -> str:
    plan, alpha = report["plan"], report["alpha"]
    e = report["expert_state"]
    lines = [
        f"## On-policy JCAC: {plan['tasks']}, window K = {report['window']}, α = {alpha:g}",
        "",
        f"Policy `{plan['policy']}` ({report['fingerprints'].get('policy')}), expert-state JCAC set `{plan['jcac']}` "
        f"(q̂ = {e['q_hat']:.4g} from {e['n']} expert-state decisions), plan {report['fingerprints'].get('plan')}. "
        "Reference A*: the scripted expert's commanded prefix from the very simulator state of each decision "
        "(simulator cloning). **Population** of the on-policy guarantee: "
        f"{report['population']}; calibration and held-out test episodes are disjoint layouts of the same tasks. "
        "Every set shares the expert-state scale head (σ); they differ in q̂ only.",
        "",
        "### Coverage where the policy goes",
        "",
        "| condition | set (calibrated on) | q̂ | held-out population coverage (95% Wilson) | all decisions of the ranking "
        "episodes | mean radius (÷ half range) | vacuous boxes / entries spanning the range | ACI from it: coverage / "
        "unbounded steps |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for condition, row in report["conditions"].items():
        for name, s in row["sets"].items():
            p, a = s["population"], s["aci"]
            lines.append(
                f"| `{condition}` | {name} ({s['label']}) | {s['q_hat']:.3f} | {_cov(p)} | {_cov(s['all_decisions'])} | "
                f"{p['mean_radius']:.3f} ({p['mean_radius_over_half_range']:.2f}) | {100 * p['vacuous_share']:.0f}% / "
                f"{100 * p['spanning_entry_share']:.0f}% | "
                f"{a['coverage']:.3f} (±{a['bound']:.3f}) / {100 * a['unbounded_share']:.0f}% |"
            )
    lines += [
        "",
        f"Paper (FabriVLA-0.9B, MT50, expert states): coverage {PAPER['coverage']}, mean radius {PAPER['mean_radius']}.",
        "",
        "Episodes and decisions per condition (calibration and test episodes stop at their drawn decision; "
        "an episode that ended before it contributes none):",
        "",
        "| condition | calibration episodes → decisions | test episodes → decisions | ranking episodes (decisions) "
        "| success of the ranking episodes |",
        "|---|---|---|---|---|",
    ]
    for condition, row in report["conditions"].items():
        lines.append(
            f"| `{condition}` | {row['calibration_episodes']} → {row['calibration_decisions']} | "
            f"{row['test_episodes']} → {row['test_decisions']} | {row['ranking']['episodes']} "
            f"({row['ranking_decisions']}) | {_cov(row['success'])} |"
        )
    lines += ["", "### By decision index (all decisions of the ranking episodes)", ""]
    bins = report["decision_bins"]
    lines += ["| condition | set | " + " | ".join(bins) + " |", "|---|---|" + "---|" * len(bins)]
    for condition, row in report["conditions"].items():
        for name, s in row["sets"].items():
            cells = [f"{c['coverage']:.2f} (n={c['n']})" if c["n"] else "—" for c in s["by_decision"]]
            lines.append(f"| `{condition}` | {name} | " + " | ".join(cells) + " |")
    lines += ["", "### Per task (held-out population; ↓: Wilson interval below 1 − α)", ""]
    first = next(iter(report["conditions"].values()))
    tasks = list(first["sets"]["on-policy"]["population"]["per_task"])
    lines += ["| condition | set | " + " | ".join(tasks) + " |", "|---|---|" + "---|" * len(tasks)]
    for condition, row in report["conditions"].items():
        for name, s in row["sets"].items():
            cells = []
            for t in tasks:
                c = s["population"]["per_task"].get(t)
                if not c or not c["n"]:
                    cells.append("—")
                    continue
                flag = " ↓" if c["wilson95"][1] < 1 - alpha else ""
                cells.append(f"{c['coverage']:.2f}{flag} (n={c['n']})")
            lines.append(f"| `{condition}` | {name} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "### Failure ranking: a risk score comparable across tasks",
        "",
        "Ranking episodes run to their end. **raw**: the episode's largest JCAC radius (env units; every set ranks "
        "alike, q̂ scales all radii by one factor). **comparable (set)**: the episode's largest per-decision risk, the "
        "rank of the decision's largest radius among that set's calibration decisions *of the same task* "
        "(needs no reference action; a task with large actions no longer ranks first). AUROC pooled over tasks "
        "(95% bootstrap); Δ: comparable − raw on the same episodes (paired bootstrap); within-task concordance "
        "cannot tell them apart (a per-task monotone rescaling leaves it unchanged up to ties). **task alone**: the "
        "median largest radius of the episode's task among the calibration decisions, no information about the "
        "episode — how much of a pooled AUROC is which task the episode belongs to.",
        "",
        "| condition | episodes (failures) | score | failure AUROC, pooled | Δ vs raw (95% paired CI) | within-task concordance |",
        "|---|---|---|---|---|---|",
    ]
    for condition, row in report["conditions"].items():
        r = row["ranking"]
        scores = dict(r["scores"])
        if row.get("ranking_refit"):
            scores |= {
                k if k.startswith("risk:") else f"{k} (refit head)": v
                for k, v in row["ranking_refit"]["scores"].items()
            }
        for name, s in scores.items():
            delta = difference_cell(s.get("minus_raw"))
            wt = "—" if s["within_task"] is None else f"{s['within_task']:.3f}"
            label = name.replace("raw_max_radius", "raw max radius").replace(
                TASK_ONLY, "task alone (its typical radius)"
            )
            if label.startswith("risk:"):
                label = f"comparable ({label.split(':', 1)[1]})"
            lines.append(
                f"| `{condition}` | {r['episodes']} ({r['failures']}) | {label} | {auroc_cell(s['auroc'])} | {delta} | {wt} |"
            )
    lines += [
        "",
        f"Paper: failure AUROC {PAPER['failure_auroc']} (its score: the raw radius).",
        "",
        "### What the on-policy set costs and buys",
        "",
        "| condition | set: coverage expert-state → it | mean radius inflation | vacuous boxes / spanning entries "
        "| AUROC: raw → comparable (its own references) |",
        "|---|---|---|---|---|",
    ]
    for condition, row in report["conditions"].items():
        ex = row["sets"]["expert-state"]["population"]
        for name in ("on-policy", REFIT):
            if name not in row["sets"]:
                continue
            op = row["sets"][name]["population"]
            r = (row["ranking_refit"] if name == REFIT else row["ranking"])["scores"]
            raw, comp = r["raw_max_radius"]["auroc"], r[f"risk:{name}"]["auroc"]
            auc = "—" if not (raw["defined"] and comp["defined"]) else f"{raw['auroc']:.3f} → {comp['auroc']:.3f}"
            inflation = op["mean_radius"] / ex["mean_radius"] if ex["mean_radius"] else math.nan
            lines.append(
                f"| `{condition}` | {name}: {ex['coverage']:.3f} → {op['coverage']:.3f} | ×{inflation:.2f} | "
                f"{100 * op['vacuous_share']:.0f}% / {100 * op['spanning_entry_share']:.0f}% | {auc} |"
            )
    if report.get("replanning"):
        lines += [
            "",
            "### Replanning on the clean ranking episodes (same items and seeds as fixed H_e)",
            "",
            "A rule that fires runs only the first step(s) of the prefix before the policy is queried again. "
            "Fixed H_e is the clean ranking run (its wall time includes the expert look-ahead at every decision, "
            "~7%); policy s / episode compares the query cost alone. Paired: episodes the rule won / lost against "
            "fixed H_e on the same seed, two-sided sign test.",
            "",
            "| rule | trigger | success (95% Wilson) | decisions / episode | short prefixes | policy s / episode "
            "| wall s / episode | won / lost (p) |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for name, r in report["replanning"].items():
            lo, hi = r["success_wilson95"]
            paired = r.get("paired_vs_fixed")
            pair = "—" if not paired else f"{paired['gained']} / {paired['lost']} ({paired['sign_test_p']:.2f})"
            wall = "—" if r["wall_s_per_episode"] is None else f"{r['wall_s_per_episode']:.1f}"
            lines.append(
                f"| {name} | {r['trigger']} | {r['successes']}/{r['episodes']} ({lo:.2f}–{hi:.2f}) | "
                f"{r['decisions_per_episode']:.1f} | {100 * r['short_prefixes']:.0f}% | "
                f"{r['policy_s_per_episode']:.2f} | {wall} | {pair} |"
            )
    total = sum(t["seconds"] for t in report["timing"].values())
    lines += [
        "",
        f"Wall time of the episodes: {total / 60:.1f} min "
        + "("
        + ", ".join(f"{k} {v['seconds'] / 60:.1f} min / {v['episodes']} ep." for k, v in report["timing"].items())
        + "). Plot: `on_policy_report.png`.",
        "",
    ]
    return "\n".join(lines)


def plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conditions = list(report["conditions"])
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    names = ["expert-state", "on-policy", "on-policy (clean)", REFIT]
    width = 0.8 / len(names)
    for i, name in enumerate(names):
        xs, ys, lo, hi = [], [], [], []
        for j, c in enumerate(conditions):
            s = report["conditions"][c]["sets"].get(name)
            if s is None or not s["population"]["n"]:
                continue
            p = s["population"]
            xs.append(j + (i - 1) * width)
            ys.append(p["coverage"])
            lo.append(p["coverage"] - p["wilson95"][0])
            hi.append(p["wilson95"][1] - p["coverage"])
        axes[0].bar(xs, ys, width, yerr=[lo, hi], capsize=3, label=name)
    axes[0].axhline(1 - report["alpha"], color="k", ls="--", lw=1, label="1 − α")
    axes[0].set_xticks(range(len(conditions)), conditions, rotation=15, fontsize=8)
    axes[0].set_ylabel("held-out on-policy coverage")
    axes[0].set_ylim(0, 1.05)
    axes[0].legend(fontsize=8)
    axes[0].set_title("coverage at the policy's states (95% Wilson)")
    bins = report["decision_bins"]
    nominal = report["conditions"].get("nominal") or report["conditions"][conditions[0]]
    for name, s in nominal["sets"].items():
        ys = [c["coverage"] if c["n"] else np.nan for c in s["by_decision"]]
        axes[1].plot(range(len(bins)), ys, marker="o", label=name)
    axes[1].axhline(1 - report["alpha"], color="k", ls="--", lw=1)
    axes[1].set_xticks(range(len(bins)), bins)
    axes[1].set_xlabel("decision index")
    axes[1].set_ylabel("coverage, all decisions (clean)")
    axes[1].set_ylim(0, 1.05)
    axes[1].legend(fontsize=8)
    axes[1].set_title("by decision index (ranking episodes)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
