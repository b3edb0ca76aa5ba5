"""The MT50 evaluation report: per-task and per-tier success, the tier average, Table 1 beside it.

Reads the episode table of a closed-loop run (:class:`~fabrivla_rl.collectors.RunBuffer`),
so the report can be rebuilt from the buffers at any time.
"""

from __future__ import annotations

import json
from pathlib import Path

from fabrivla_rl.analysis.success import PAPER_TABLE1, success_summary
from fabrivla_rl.envs.mt50 import TIERS


def to_markdown(summary: dict, title: str) -> str:
    lines = [f"## {title}", "", "| tier | tasks | success | 95% Wilson (pooled) |", "|---|---|---|---|"]
    for tier, v in summary["tiers"].items():
        lo, hi = v["wilson95_pooled"]
        lines.append(f"| {tier} | {v['tasks']} | {v['rate']:.3f} | {lo:.3f}–{hi:.3f} |")
    if "average_of_tiers" in summary:
        lines += ["", f"Average (mean of the four tier scores): **{summary['average_of_tiers']:.3f}**"]
    lines += ["", "| task | episodes | success | 95% Wilson |", "|---|---|---|---|"]
    for task, v in summary["tasks"].items():
        lo, hi = v["wilson95"]
        lines.append(f"| {task} | {v['episodes']} | {v['rate']:.2f} | {lo:.2f}–{hi:.2f} |")
    return "\n".join(lines) + "\n"


def plot_tiers(summary: dict, path: Path, label: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tiers = list(TIERS)
    rows = {label: [100 * summary["tiers"].get(t, {}).get("rate", float("nan")) for t in tiers]} | PAPER_TABLE1
    fig, ax = plt.subplots(figsize=(10, 4))
    width = 0.8 / len(rows)
    for i, (name, vals) in enumerate(rows.items()):
        ax.bar(np.arange(len(tiers)) + i * width, vals, width, label=name, edgecolor="k" if name == label else None)
    ax.set_xticks(np.arange(len(tiers)) + 0.4 - width / 2, tiers)
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7, ncol=5, loc="upper center", bbox_to_anchor=(0.5, -0.08))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(outcomes: dict, out: Path, label: str, extra: dict) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    summary = success_summary(outcomes) | extra
    (out / "eval.json").write_text(json.dumps(summary, indent=2))
    (out / "eval.md").write_text(to_markdown(summary, f"MT50 evaluation: {label}"))
    plot_tiers(summary, out / "eval.png", label)
    return summary


def report_from_run(buffer, out: Path, label: str, extra: dict) -> dict:
    """The evaluation report of a run's episode table (episodes that failed to run count as failures)."""
    outcomes: dict[str, list[bool]] = {}
    failed = 0
    for row in buffer.episode_rows():
        outcomes.setdefault(row.task, []).append(row.success)
        failed += row.failed
    return write_report(outcomes, out, label, extra | {"episodes_failed_to_run": failed})
