"""Success-rate summaries: per task and per tier with Wilson intervals, and the MT50 average."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from fabrivla_rl.analysis.calibration_metrics import wilson_interval
from fabrivla_rl.envs.mt50 import TIERS, mt50_average

#: Table 1 of the paper: per-tier MT50 success (%) as reported by each method's paper.
PAPER_TABLE1 = {
    "TinyVLA": (77.6, 21.5, 11.4, 15.8),
    "pi0": (71.8, 48.2, 41.7, 30.0),
    "SmolVLA": (87.1, 51.8, 70.0, 64.0),
    "RoboTron-Mani": (85.5, 67.7, 76.7, 81.0),
    "Evo-1": (89.2, 76.8, 77.2, 79.2),
    "Evo-Depth": (83.1, 84.7, 87.3, 82.4),
    "LA4VLA": (88.9, 94.5, 66.7, 100.0),
    "FabriVLA (paper)": (95.0, 88.2, 86.7, 90.0),
}


def success_summary(outcomes: Mapping[str, Sequence[bool]]) -> dict:
    """``outcomes``: task -> one success flag per episode."""
    tasks = {}
    for task, flags in outcomes.items():
        k, n = int(sum(flags)), len(flags)
        tasks[task] = {"episodes": n, "successes": k, "rate": k / n, "wilson95": list(wilson_interval(k, n))}
    tiers = {}
    for tier, names in TIERS.items():
        flags = [f for t in names if t in outcomes for f in outcomes[t]]
        rates = [tasks[t]["rate"] for t in names if t in tasks]
        if rates:
            k, n = int(sum(flags)), len(flags)
            tiers[tier] = {"tasks": len(rates), "rate": sum(rates) / len(rates), "wilson95_pooled": list(wilson_interval(k, n))}
    summary = {"tasks": tasks, "tiers": tiers}
    if len(tiers) == len(TIERS):
        summary["average_of_tiers"] = mt50_average({t: v["rate"] for t, v in tasks.items()})
    return summary
