"""The per-task table of scripted-expert success over a demonstration dataset."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fabrivla_rl.analysis.success import average_of_groups, group_scores
from fabrivla_rl.data.demo_dataset import EpisodeRecord
from fabrivla_rl.envs.suite import Suite

COLUMNS = (
    "task",
    "group",
    "attempted",
    "succeeded",
    "discarded",
    "errors",
    "success_rate",
    "mean_length",
    "mean_first_success",
)


def summarize(records: Sequence[EpisodeRecord], tasks: Sequence[str], seeds: Sequence[int], suite: Suite) -> list[dict]:
    """One row per task over the episodes of ``seeds`` (other records in the dataset are ignored)."""
    wanted = set(seeds)
    rows = []
    for task in tasks:
        recs = [r for r in records if r.task == task and r.seed in wanted]
        ok = [r for r in recs if r.success]
        firsts = [r.first_success_step for r in ok]
        rows.append(
            {
                "task": task,
                "group": suite.group_of(task),
                "attempted": len(recs),
                "succeeded": len(ok),
                "discarded": sum(not r.kept for r in recs),
                "errors": sum(r.error is not None for r in recs),
                "success_rate": len(ok) / len(recs) if recs else float("nan"),
                "mean_length": float(np.mean([r.length for r in ok])) if ok else float("nan"),
                "mean_first_success": float(np.mean(firsts)) if firsts else float("nan"),
            }
        )
    return rows


def to_markdown(rows: Sequence[dict], title: str, suite: Suite) -> str:
    def fmt(v):
        return f"{v:.2f}" if isinstance(v, float) else str(v)

    lines = [f"## {title}", "", "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(fmt(r[c]) for c in COLUMNS) + " |" for r in rows]
    attempted = sum(r["attempted"] for r in rows)
    succeeded = sum(r["succeeded"] for r in rows)
    discarded = sum(r["discarded"] for r in rows)
    lines += ["", f"Total: {succeeded}/{attempted} successful episodes kept, {discarded} discarded."]
    rates = {r["task"]: r["success_rate"] for r in rows if r["attempted"]}
    scores = group_scores(rates, suite.groups)
    lines.append("Group success: " + ", ".join(f"{g} {s:.2f}" for g, s in scores.items() if not np.isnan(s)) + ".")
    if not any(np.isnan(s) for s in scores.values()):
        lines.append(f"Average ({suite.group_average}): {average_of_groups(rates, suite.groups):.3f}.")
    return "\n".join(lines) + "\n"


def write_summary(rows: Sequence[dict], out: Path, title: str, suite: Suite) -> str:
    """Write ``summary.md`` and ``summary.json`` into ``out``; return the Markdown."""
    markdown = to_markdown(rows, title, suite)
    (out / "summary.md").write_text(markdown)
    (out / "summary.json").write_text(json.dumps({"title": title, "suite": suite.name, "rows": list(rows)}, indent=2))
    return markdown
