"""Re-collect a couple of a committed study's episodes and compare them, row for row, with its tables.

Re-rendering a report from its tables catches an edited report; it cannot catch code that now
collects something else (a changed executor, perturbation, policy loader or simulator
version). ``fabrivla-rl reproduce --check`` therefore re-runs a few of the study's own plan
items — the same tasks, seeds and conditions, the same locked policy and JCAC set — in a
scratch folder and compares their episode rows (outcome, length, decisions, radii) and decision
rows with the committed tables.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import replace
from pathlib import Path

#: Columns compared per episode and per decision (floats within the tolerance; the rest exactly).
EPISODE_COLUMNS = ("success", "length", "decisions", "max_radius", "max_radius_first_k", "failed")
DECISION_COLUMNS = ("decision", "step", "max_radius", "mean_radius", "score")
#: A learned policy batched over other workers sums float32 in another order (docs/reliability.md).
TOLERANCE = 1e-4


def recollect_stress(out: Path, episodes: int = 2, progress: bool = False) -> list[str]:
    """Differences between ``episodes`` re-collected plan items of a stress study and its tables."""
    from fabrivla_rl.data import RunBuffer, RunPlan
    from fabrivla_rl.data.tables import compact, read_table
    from fabrivla_rl.pipelines.collection import run_plan
    from fabrivla_rl.policies.loading import load_collection_policy
    from fabrivla_rl.studies.stress.plan import StressPlan

    lock = json.loads((out / "lock.json").read_text())
    plan = StressPlan.load(out / "lock.json", lock["plan"])
    loaded = load_collection_policy(plan.policy, jcac=plan.jcac)
    full = plan.run_plan(loaded.suite)
    picked = [full[i] for i in sorted({0, len(full) // 2, len(full) - 1})][:episodes]
    sample = RunPlan(replace(item, item=i) for i, item in enumerate(picked))
    committed_episodes = read_table(out / "tables" / "run.episodes.parquet")
    committed_decisions = read_table(out / "tables" / "run.decisions.parquet")
    with tempfile.TemporaryDirectory(prefix="fabrivla-recollect-") as scratch:
        run_plan(
            sample,
            Path(scratch) / "run",
            loaded,
            plan.collect_config(workers=1),
            progress=progress,
            say=lambda *a, **k: None,
        )
        buffer = RunBuffer(Path(scratch) / "run")
        fresh_episodes, fresh_decisions = buffer.episodes_frame(), compact(buffer.decisions_frame())
    problems = []
    for new_id, item in enumerate(picked):
        old = committed_episodes[committed_episodes["item"] == item.item]
        new = fresh_episodes[fresh_episodes["item"] == new_id]
        what = f"episode {item.task} seed {item.seed} under {item.condition}"
        problems += _rows_differ(old, new, EPISODE_COLUMNS, what)
        old_d = committed_decisions[committed_decisions["item"] == item.item]
        new_d = fresh_decisions[fresh_decisions["item"] == new_id]
        problems += _rows_differ(old_d, new_d, DECISION_COLUMNS, f"the decisions of the {what}")
    return problems


def _rows_differ(old, new, columns, what: str) -> list[str]:
    import numpy as np

    if len(old) != len(new):
        return [f"{what}: {len(new)} rows re-collected, {len(old)} committed"]
    for column in columns:
        if column not in old or column not in new:
            continue
        a, b = old[column].to_numpy(), new[column].to_numpy()
        if a.dtype.kind == "f" or b.dtype.kind == "f":
            a, b = a.astype(float), b.astype(float)
            same = np.allclose(a, b, rtol=TOLERANCE, atol=TOLERANCE, equal_nan=True)
        else:
            same = [None if x != x else x for x in a] == [None if y != y else y for y in b]
        if not same:
            return [f"{what}: {column} re-collected {b.tolist()[:5]}, committed {a.tolist()[:5]}"]
    return []


#: study kind (the command's second word) -> its re-collector
RECOLLECTORS = {"stress": recollect_stress}


def recollect_problems(entry, out: Path) -> list[str]:
    """One line per study entry whose re-collected episodes differ from its committed tables."""
    kind = entry.command[1] if entry.command[:1] == ["study"] and len(entry.command) > 1 else None
    if kind not in RECOLLECTORS or not (out / "tables").is_dir():
        return []
    found = RECOLLECTORS[kind](out)
    return [f"{entry.name}: {found[0]}" + (f" (and {len(found) - 1} more)" if len(found) > 1 else "")] if found else []
