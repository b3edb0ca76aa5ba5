"""The evaluation report of a closed-loop run: per-task and per-group success, the group
average, and the suite's published reference results beside it (MT50: the paper's Table 1).

Reads the episode table of a run (:class:`~fabrivla_rl.data.RunBuffer`), so the report can
be rebuilt from the buffers at any time. The suite's task table is read, never its
simulator.
"""

from __future__ import annotations

import json
from pathlib import Path

from fabrivla_rl.analysis.success import success_summary


def to_markdown(summary: dict, title: str) -> str:
    lines = [f"## {title}", "", "| group | tasks | success | 95% Wilson (pooled) |", "|---|---|---|---|"]
    for group, v in summary["groups"].items():
        lo, hi = v["wilson95_pooled"]
        lines.append(f"| {group} | {v['tasks']} | {v['rate']:.3f} | {lo:.3f}–{hi:.3f} |")
    if "average_of_groups" in summary:
        lines += ["", f"Average: **{summary['average_of_groups']:.3f}** ({summary['group_average']})"]
    lines += ["", "| task | episodes | success | 95% Wilson |", "|---|---|---|---|"]
    for task, v in summary["tasks"].items():
        lo, hi = v["wilson95"]
        lines.append(f"| {task} | {v['episodes']} | {v['rate']:.2f} | {lo:.2f}–{hi:.2f} |")
    return "\n".join(lines) + "\n"


def plot_groups(summary: dict, path: Path, label: str, groups: list[str], reference: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = {label: [100 * summary["groups"].get(g, {}).get("rate", float("nan")) for g in groups]} | dict(reference)
    fig, ax = plt.subplots(figsize=(10, 4))
    width = 0.8 / len(rows)
    for i, (name, vals) in enumerate(rows.items()):
        ax.bar(np.arange(len(groups)) + i * width, vals, width, label=name, edgecolor="k" if name == label else None)
    ax.set_xticks(np.arange(len(groups)) + 0.4 - width / 2, groups)
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7, ncol=5, loc="upper center", bbox_to_anchor=(0.5, -0.08))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(outcomes: dict, out: Path, label: str, extra: dict, suite) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    summary = success_summary(outcomes, suite.groups) | {"suite": suite.name, "group_average": suite.group_average}
    summary |= extra
    title = f"{suite.description or suite.name} evaluation: {label}"
    (out / "eval.json").write_text(json.dumps(summary, indent=2))
    (out / "eval.md").write_text(to_markdown(summary, title))
    plot_groups(summary, out / "eval.png", label, list(suite.groups), suite.reference_results)
    return summary


def report_from_run(buffer, out: Path, label: str, extra: dict) -> dict:
    """The evaluation report of a run's episode table (episodes that failed to run count as failures)."""
    from fabrivla_rl.envs.suite import get_suite

    outcomes: dict[str, list[bool]] = {}
    failed = 0
    for row in buffer.episode_rows():
        outcomes.setdefault(row.task, []).append(row.success)
        failed += row.failed
    suite = get_suite(buffer.record()["suite"])
    return write_report(outcomes, out, label, extra | {"episodes_failed_to_run": failed}, suite)


def run_summary_markdown(buffer) -> str:
    """Success per task and condition of a run buffer (k/n), the table ``collect`` prints and writes."""
    frame = buffer.episodes_frame()
    conditions = list(dict.fromkeys(frame["condition"]))
    lines = ["| task | " + " | ".join(f"`{c}`" for c in conditions) + " |", "|---|" + "---|" * len(conditions)]
    for task in dict.fromkeys(frame["task"]):
        cells = []
        for c in conditions:
            ep = frame[(frame["task"] == task) & (frame["condition"] == c)]
            cells.append(f"{int(ep['success'].sum())}/{len(ep)}" if len(ep) else "—")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    totals = [frame[frame["condition"] == c] for c in conditions]
    lines.append(
        "| **all** | "
        + " | ".join(f"**{int(t['success'].sum())}/{len(t)}** ({t['success'].mean():.1%})" for t in totals)
        + " |"
    )
    failed = int(frame["failed"].sum())
    if failed:
        lines.append(f"\n{failed} episode(s) could not run to their end (see `error` in the episode table).")
    return "\n".join(lines) + "\n"
