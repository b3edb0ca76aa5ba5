"""The demo's report folder: ``report.md`` / ``report.json`` and the studies' plots, beside the paper.

Reads what the stages wrote (the policy's held-out check, the JCAC calibration report, the
closed-loop stress report and its run buffer); every number is taken from there, so the
report agrees with the buffers by construction (the demo test recomputes them).
"""

from __future__ import annotations

import json
import os
import platform
import shutil

from fabrivla_rl.data import RunBuffer
from fabrivla_rl.studies.table_cells import auroc_cell, difference_cell

#: What the paper reports for the same measurements (FabriVLA-0.9B, MT50, on GPUs).
PAPER = {
    "jcac_coverage": "88.80% (86.3–90.9)",
    "jcac_mean_radius": 0.480,
    "global_mean_radius": 1.606,
    "clean_failure_auroc": "0.664 (0.577–0.745)",
    "mt50_average_success": "90.0%",
}


def _machine() -> str:
    import torch

    return (
        f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__} "
        f"({torch.get_num_threads()} threads)"
        + (f", {torch.cuda.get_device_name()}" if torch.cuda.is_available() else "")
    )


def _on_policy_summary(on_policy: dict, run_dir, n_boot: int) -> dict:
    """The on-policy row: held-out coverage of both sets, and the comparable risk's ranking of the closed loop."""
    from fabrivla_rl.analysis.calibration_metrics import wilson_interval
    from fabrivla_rl.studies.on_policy.report import run_ranking

    coverage = {}
    for name, c in on_policy["coverage"].items():
        lo, hi = wilson_interval(c["covered"], c["n"]) if c["n"] else (None, None)
        coverage[name] = c | {"coverage": c["covered"] / c["n"] if c["n"] else None, "wilson95": [lo, hi]}
    artifact = on_policy["artifact"]
    ranking = {
        condition: run_ranking(run_dir, {"on-policy": artifact}, n_boot=n_boot, condition=condition)
        for condition in dict.fromkeys(e.condition for e in RunBuffer(run_dir).episode_rows())
    }
    return {
        "label": artifact.label(),
        "n": artifact.n,
        "window": on_policy["window"],
        "coverage": coverage,
        "ranking": {
            c: {
                "episodes": r["episodes"],
                "failures": r["failures"],
                "raw": r["scores"]["raw_max_radius"]["auroc"],
                "comparable": r["scores"]["risk:on-policy"]["auroc"],
                "difference": r["scores"]["risk:on-policy"]["minus_raw"],
            }
            for c, r in ranking.items()
        },
    }


def demo_report(
    request, policy: str, paths: dict, stress: dict, on_policy: dict, videos: list[dict], stage_seconds: dict
) -> dict:
    """Write ``report.md`` / ``report.json``, the review page, the plots and the compact tables of
    the demo's closed-loop runs (``tables/``) into ``paths["report"]``; ``stage_seconds`` is each
    computing stage's time as last run (a resumed demo keeps the time of the stages it skipped)."""
    from fabrivla_rl.data.tables import write_tables

    out = paths["report"]
    out.mkdir(parents=True, exist_ok=True)
    check = json.loads((paths["policy_run"] / "train.json").read_text())
    calibration = json.loads((paths["jcac"] / "calibration_report.json").read_text())
    episodes = RunBuffer(paths["closed_loop"] / "run").episode_rows()
    per_task: dict[str, dict[str, list[bool]]] = {}
    for row in episodes:
        per_task.setdefault(row.task, {}).setdefault(row.condition, []).append(bool(row.success))
    conditions = stress["conditions"]
    report = {
        "request": {k: v for k, v in vars(request).items()},
        "policy": policy,
        "machine": _machine(),
        "seconds": sum(stage_seconds.values()),
        "stage_seconds": stage_seconds,
        "model": f"FabriVLA {request.config + ' trained here' if request.train else 'reference policy (small, MT10)'}",
        "heldout_prefix_mae": check.get("heldout_prefix_mae_policy"),
        "heldout_prefix_mae_mean_chunk": check.get("heldout_prefix_mae_mean_chunk"),
        "calibration": {
            name: {k: m[k] for k in ("coverage", "coverage_wilson95", "mean_radius", "q_hat")}
            for name, m in calibration["methods"].items()
        },
        "calibration_n": calibration["n"],
        "closed_loop": {
            c: {k: v[k] for k in ("episodes", "successes", "success", "success_wilson95", "auroc_max_radius")}
            | {"success_drop_points": v.get("success_drop_points"), "coverage": v.get("coverage")}
            for c, v in conditions.items()
        },
        "per_task": {
            t: {c: {"successes": sum(v), "episodes": len(v)} for c, v in cs.items()} for t, cs in per_task.items()
        },
        "on_policy": _on_policy_summary(on_policy, paths["closed_loop"] / "run", n_boot=2000),
        "videos": [v | {"video": None if v["video"] is None else _relative(v["video"], out)} for v in videos],
        "paper": PAPER,
    }
    from fabrivla_rl.studies.review_page import write_review_page

    write_review_page(
        paths["closed_loop"] / "run",
        out / "review.html",
        title=f"fabrivla-rl demo: {len(episodes)} closed-loop episodes, ranked by risk",
        calibration=on_policy["expert"],
        risk_calibration=on_policy["artifact"],
    )
    for run in ("closed_loop", "on_policy"):  # what its figures are computed from, as every study keeps them
        write_tables(paths[run], out / "tables" / run)
    (out / "report.json").write_text(json.dumps(report, indent=2))
    (out / "report.md").write_text(to_markdown(report))
    for src in (
        paths["jcac"] / "calibration_report.png",
        paths["closed_loop"] / "stress_report.png",
        paths["policy_run"] / "loss.png",
    ):
        if src.exists():
            shutil.copy(src, out / src.name)
    return report


def _relative(path: str, out) -> str:
    import os
    from pathlib import Path

    return Path(os.path.relpath(Path(path).resolve(), out.resolve())).as_posix()


def to_markdown(r: dict) -> str:
    req = r["request"]
    conds = list(r["closed_loop"])
    lines = [
        "# fabrivla-rl demo report",
        "",
        f"**{r['model']}** (`{r['policy']}`) on {req['tasks']}; {r['machine']}; {r['seconds'] / 60:.1f} min. "
        "**A different model and scale from the paper's (FabriVLA-0.9B on MT50, GPUs)**: its figures are shown for "
        "reference only.",
        "",
        "## Policy",
        "",
        f"Held-out executed-prefix MAE (dev-split demonstrations, env units): **{r['heldout_prefix_mae']:.4f}**"
        + (
            f" (per-task mean chunk: {r['heldout_prefix_mae_mean_chunk']:.4f})"
            if r.get("heldout_prefix_mae_mean_chunk")
            else ""
        ),
        "",
        f"## JCAC calibration (α = {req['alpha']}; expert-state decisions, one per episode: "
        + ", ".join(f"{k.replace('_', '-')} {v}" for k, v in r["calibration_n"].items())
        + ")",
        "",
        "| method | test coverage | 95% Wilson | mean radius | paper |",
        "|---|---|---|---|---|",
    ]
    paper = {
        "Global radius": f"mean radius {PAPER['global_mean_radius']}",
        "JCAC": f"coverage {PAPER['jcac_coverage']}, mean radius {PAPER['jcac_mean_radius']}",
    }
    for name, m in r["calibration"].items():
        lo, hi = m["coverage_wilson95"]
        lines.append(
            f"| {name} | {m['coverage']:.3f} | {lo:.3f}–{hi:.3f} | {m['mean_radius']:.3f} | {paper.get(name, '—')} |"
        )
    lines += [
        "",
        "## Closed loop (policy + JCAC in the loop)",
        "",
        f"{req['episodes']} episodes per task and condition, each at most "
        + (f"{req['max_steps']} control steps." if req.get("max_steps") else "the suite's horizon."),
        "",
        "| condition | success | 95% Wilson | failure AUROC of the episode max radius (95% bootstrap) | Δ success (points) | coverage at expert states |",
        "|---|---|---|---|---|---|",
    ]
    for c, v in r["closed_loop"].items():
        lo, hi = v["success_wilson95"]
        cov = v.get("coverage") or {}
        cov_s = f"{cov['coverage']:.3f} (n = {cov['n']})" if cov.get("applies") else "—"
        drop = None if c == "nominal" else v.get("success_drop_points")
        lines.append(
            f"| `{c}` | {v['successes']}/{v['episodes']} | {lo:.2f}–{hi:.2f} | {auroc_cell(v['auroc_max_radius'])} | "
            f"{'—' if drop is None else f'{-drop:+.1f}'} | {cov_s} |"
        )
    lines += [
        "",
        f"Paper: clean failure AUROC {PAPER['clean_failure_auroc']}; MT50 average success "
        f"{PAPER['mt50_average_success']}.",
        "",
        "Per task:",
        "",
        "| task | " + " | ".join(f"`{c}`" for c in conds) + " |",
        "|---|" + "---|" * len(conds),
    ]
    for task, cs in r["per_task"].items():
        cells = [f"{cs[c]['successes']}/{cs[c]['episodes']}" if c in cs else "—" for c in conds]
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    op = r.get("on_policy")
    if op:
        lines += [
            "",
            f"## On-policy JCAC (demo size: {op['n']} calibration decisions at the policy's own clean states)",
            "",
            f"Calibrated on {op['label']}; expert references by simulator cloning. Held-out on-policy decisions "
            "(other layouts, the same law):",
            "",
            "| set | q̂ | held-out on-policy coverage | 95% Wilson | mean radius |",
            "|---|---|---|---|---|",
        ]
        for name, c in op["coverage"].items():
            if not c["n"]:
                lines.append(f"| {name} | {c['q_hat']:.3f} | — (no decision) | — | — |")
                continue
            lo, hi = c["wilson95"]
            lines.append(
                f"| {name} | {c['q_hat']:.3f} | {c['coverage']:.3f} (n = {c['n']}) | {lo:.3f}–{hi:.3f} | "
                f"{c['mean_radius']:.3f} |"
            )
        lines += [
            "",
            "Failure ranking of the closed-loop episodes, pooled over tasks: the raw largest radius against the "
            "task-comparable risk (the rank among the on-policy calibration decisions of the same task; the review "
            "page's default order):",
            "",
            "| condition | episodes (failures) | raw max radius | comparable risk | Δ (paired 95% CI) |",
            "|---|---|---|---|---|",
        ]
        for c, v in op["ranking"].items():
            delta = difference_cell(v["difference"])
            lines.append(
                f"| `{c}` | {v['episodes']} ({v['failures']}) | {auroc_cell(v['raw'])} | {auroc_cell(v['comparable'])} | {delta} |"
            )
    if r.get("videos"):
        lines += [
            "",
            "Videos (every control step) of the highest- and lowest-risk episodes, each replayed by seed after the "
            "ranking and checked against the stored episode (outcome and executed actions):",
            "",
            "| rank | episode | outcome | replay as stored | video |",
            "|---|---|---|---|---|",
        ]
        for v in sorted(r["videos"], key=lambda v: v["rank"]):
            link = f"[mp4]({v['video']})" if v["video"] and v["matches"] else "—"
            outcome = "success" if v["success"] else "failure"
            lines.append(f"| {v['rank']} | {v['item']} | {outcome} | {'yes' if v['matches'] else 'no'} | {link} |")
    lines += [
        "",
        "Plots: `calibration_report.png` (JCAC), `stress_report.png` (closed loop)"
        + (", `loss.png` (training)" if req["train"] else "")
        + ". Episodes ranked by risk, with the frames the "
        "policy saw: `review.html` (opens from disk).",
        "",
    ]
    return "\n".join(lines)
