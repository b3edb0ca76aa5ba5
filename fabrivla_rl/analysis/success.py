"""Success-rate summaries: per task and per task group with Wilson intervals, and the group average.

Task groups come in as arguments (a suite's ``groups``, e.g. MT50's tiers); nothing here
knows a suite.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from fabrivla_rl.analysis.calibration_metrics import wilson_interval


def group_scores(success_rate: Mapping[str, float], groups: Mapping[str, Sequence[str]]) -> dict[str, float]:
    """Mean success per group over the tasks present in ``success_rate``; NaN for empty groups."""
    grouped = {t for tasks in groups.values() for t in tasks}
    unknown = sorted(set(success_rate) - grouped)
    if unknown:
        raise ValueError(f"tasks in no group: {unknown}")
    scores = {}
    for group, tasks in groups.items():
        vals = [float(success_rate[t]) for t in tasks if t in success_rate]
        scores[group] = float(np.mean(vals)) if vals else float("nan")
    return scores


def average_of_groups(success_rate: Mapping[str, float], groups: Mapping[str, Sequence[str]]) -> float:
    """The mean of the group scores (MT50's reported average: the mean of the four tier scores).

    Every group must have at least one task, otherwise the average is undefined.
    """
    scores = group_scores(success_rate, groups)
    missing = [g for g, s in scores.items() if np.isnan(s)]
    if missing:
        raise ValueError(f"the average of groups needs every group; no tasks for {', '.join(missing)}")
    return float(np.mean(list(scores.values())))


def success_summary(outcomes: Mapping[str, Sequence[bool]], groups: Mapping[str, Sequence[str]]) -> dict:
    """``outcomes``: task -> one success flag per episode; ``groups``: group -> its tasks."""
    tasks = {}
    for task, flags in outcomes.items():
        k, n = int(sum(flags)), len(flags)
        tasks[task] = {"episodes": n, "successes": k, "rate": k / n, "wilson95": list(wilson_interval(k, n))}
    summary_groups = {}
    for group, names in groups.items():
        flags = [f for t in names if t in outcomes for f in outcomes[t]]
        rates = [tasks[t]["rate"] for t in names if t in tasks]
        if rates:
            k, n = int(sum(flags)), len(flags)
            summary_groups[group] = {
                "tasks": len(rates),
                "rate": sum(rates) / len(rates),
                "wilson95_pooled": list(wilson_interval(k, n)),
            }
    summary = {"tasks": tasks, "groups": summary_groups}
    if len(summary_groups) == len(groups):
        summary["average_of_groups"] = average_of_groups({t: v["rate"] for t, v in tasks.items()}, groups)
    return summary
