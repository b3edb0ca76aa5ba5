"""Re-render a committed study report from its committed compact tables and compare it with the committed JSON.

What ``fabrivla-rl reproduce --check`` does for every study whose folder holds tables: its
headline figures are recomputed with pandas (:mod:`fabrivla_rl.reproduce.headlines`, every
study kind) and, where a report is a function of its tables alone (the stress study), the whole
report is rebuilt by the study's own code from ``tables/*.parquet`` (no simulator, no policy:
seconds), so a report edited by hand, tables that no longer say what the report says, or
report code that changed what it computes all fail, naming the entry. The other kinds' reports
also draw on what the tables leave out (per-step prefixes for on-policy refits, held-out
errors of trained variants), so their headline figures are what is re-derived.
"""

from __future__ import annotations

import json
from pathlib import Path


def rerender_stress(out: Path) -> tuple[dict, dict]:
    """``(rebuilt, committed)`` stress reports of a study folder."""
    from fabrivla_rl.data.tables import read_table
    from fabrivla_rl.studies.stress.plan import StressPlan
    from fabrivla_rl.studies.stress.report import build_stress_report

    committed = json.loads((out / "stress_report.json").read_text())
    lock = json.loads((out / "lock.json").read_text())  # the declared plan, as locked
    plan = StressPlan.load(out / "lock.json", lock["plan"])
    coverage = {c: row.get("coverage") for c, row in committed["conditions"].items()}
    episodes = read_table(out / "tables" / "run.episodes.parquet")
    decisions = read_table(out / "tables" / "run.decisions.parquet")
    rebuilt = build_stress_report(plan, committed["fingerprints"], coverage, episodes, decisions, committed["seconds"])
    return rebuilt, committed


#: study kind (the command's second word) -> its re-renderer
RERENDERERS = {"stress": rerender_stress}


def rerender_problems(entry, out: Path, tolerance: float = 1e-9) -> list[str]:
    """One line per study entry whose report does not follow from its tables (empty: it does, or no tables)."""
    from fabrivla_rl.reproduce.compare import close_values, drop_timing, first_of
    from fabrivla_rl.reproduce.headlines import CHECKS, kind_of

    kind = kind_of(entry.command)
    if kind not in CHECKS or not (out / "tables").is_dir():
        return []
    report_file, headline_check = CHECKS[kind]
    found = headline_check(out, json.loads((out / report_file).read_text()))
    if found:
        return first_of(entry.name, found)
    if kind not in RERENDERERS:
        return []
    rebuilt, committed = RERENDERERS[kind](out)
    rebuilt = json.loads(json.dumps(rebuilt))  # what the JSON file holds (tuples as lists, NaN kept)
    if close_values(drop_timing(rebuilt), drop_timing(committed), tolerance):
        return []
    return [
        f"{entry.name}: its report does not follow from its committed tables (re-rendered with the {kind} study's code)"
    ]
