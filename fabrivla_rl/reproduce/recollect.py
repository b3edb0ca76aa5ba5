"""Re-collect a couple of a committed study's episodes and compare them, row for row, with its tables.

Re-rendering a report from its tables catches an edited report; it cannot catch code that now
collects something else (a changed executor, perturbation, policy loader or simulator
version). ``fabrivla-rl reproduce --check`` therefore re-runs a few of the episodes a study's
tables hold — the same task, layout, condition and policy-noise seed, the same policy and JCAC
set, the run's own settings (kept in each episode table's metadata, :func:`run_record`) — in a
scratch folder, and compares their episode rows (outcome, length, decisions, radii) and
decision rows with the committed ones. This works alike for every study kind: what a study
collects is a set of run buffers, and each table says how its run was collected.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from fabrivla_rl.reproduce.compare import first_of

#: What is compared, and why not more. A learned policy's batched float32 sums depend on which
#: episodes shared its batch (docs/reliability.md), so an episode collected alone is the committed
#: one plus float noise, and the closed loop amplifies that noise: in the simulator state slowly
#: (LIBERO, FabriVLA: 5e-8 at decision 4, past 1e-4 by decision 5 in another episode), in the radius fast (the same
#: episode's radius 8 % off at decision 4; an MT10 v3 episode's 1.6 % at decision 10). So:
#:
#: * the first decision, which sees only the reset observation: its radii and score within
#:   :data:`FIRST_RTOL` (a policy, JCAC, observation, renderer or reset change moves them more);
#: * the trajectory: each decision's simulator state (``true_state``, else ``observed_state``)
#:   within :data:`STATE_ATOL` of the committed one for the first :data:`FIRST_K` decisions
#:   (float noise stays far below it; a changed executor, perturbation or dynamics does not), and
#:   the control step of every decision whose state still agrees;
#: * the episode's outcome, length, decision count and events, exactly, when its state agreed at
#:   every decision (the same trajectory); an episode that float noise took elsewhere later on is
#:   reported as such, not as a difference.
EPISODE_COLUMNS = ("success", "length", "decisions", "failed", "constraint_events")
STEP_COLUMNS = ("decision", "step")
FIRST_COLUMNS = (*STEP_COLUMNS, "max_radius", "mean_radius", "score")
STATE_COLUMNS = ("true_state", "observed_state")
FIRST_K = 3
FIRST_RTOL = 1e-3
STATE_ATOL = 1e-3
RTOL, ATOL = FIRST_RTOL, 1e-6
ITEM_FIELDS = ("suite", "task", "split", "episode", "seed", "condition", "rollout")


def recollectable(out: Path) -> tuple[list[tuple[Path, dict]], list[str]]:
    """``([(episode table, its run record)], [why a table is not re-collectable])`` of a study folder."""
    from fabrivla_rl.data.tables import run_record
    from fabrivla_rl.policies.loading import policy_from_label

    found, skipped = [], []
    for table in sorted((out / "tables").glob("*.episodes.parquet")):
        record = run_record(table)
        if record is None:
            skipped.append(f"{table.name}: written before tables kept their run's settings")
        elif "monitor" in record["settings"].get("replan", {}):
            skipped.append(f"{table.name}: its context-monitor rule is recorded by digest only")
        elif (source := policy_from_label(record["settings"]["policy"])) is None or not _exists(source["spec"]):
            skipped.append(f"{table.name}: its policy ({record['settings']['policy']}) is not committed")
        else:
            found.append((table, record))
    return found, skipped


def pick(out: Path, episodes: int = 2, frames: dict | None = None) -> tuple[list[tuple[Path, dict, int]], list[str]]:
    """``episodes`` episodes spread over the study's re-collectable tables (the first table, the last,
    evenly between), the shortest episode of each: ``[(table, record, row)]``.

    The shortest, because a learned policy's batched float32 sums depend on which episodes share
    its batch (docs/reliability.md): a long episode amplifies a 1e-7 difference into another
    trajectory, which is not the code drift this looks for; short ones are also quick. ``frames``
    keeps the tables read (path -> frame) for the caller that re-collects them."""
    found, skipped = recollectable(out)
    if not found:
        return [], skipped
    chosen = sorted({round(k * (len(found) - 1) / max(episodes - 1, 1)) for k in range(episodes)})
    picks = []
    for i in chosen:
        table, record = found[i]
        lengths = _read(table, frames)["length"].reset_index(drop=True)
        share = 1 + (episodes - len(chosen) if i == chosen[0] else 0)  # fewer tables than episodes: more from the first
        picks += [(table, record, int(row)) for row in lengths.sort_values(kind="stable").index[:share]]
    return picks, skipped


def recollect_study(out: Path, episodes: int = 2, progress: bool = False, say=None) -> tuple[list[str], list[str]]:
    """``(differences, skipped)`` of ``episodes`` re-collected episodes of a study against its tables."""
    frames = {}
    picks, skipped = pick(out, episodes, frames)
    problems, policies = [], {}
    for table, record, row in picks:
        if say is not None:
            say(f"{out.name}: re-collecting episode {row} of {table.name} ({record['settings']['policy']})")
        problems += _recollect_one(table, record, row, progress, policies, frames, say)
    return problems, skipped


def _read(table: Path, frames: dict | None):
    from fabrivla_rl.data.tables import read_table

    if frames is None:
        return read_table(table)
    if table not in frames:
        frames[table] = read_table(table)
    return frames[table]


def _recollect_one(
    table: Path, record: dict, row: int, progress: bool, policies: dict, frames: dict, say=None
) -> list[str]:
    from fabrivla_rl.collectors.config import CollectConfig
    from fabrivla_rl.data import PlanItem, RunBuffer, RunPlan
    from fabrivla_rl.data.tables import compact
    from fabrivla_rl.pipelines.collection import run_plan

    settings = record["settings"]
    episodes = _read(table, frames)
    committed = episodes.iloc[row]
    fields = {
        k: committed[k].item() if hasattr(committed[k], "item") else committed[k] for k in ITEM_FIELDS if k in committed
    }
    item = PlanItem(item=0, **fields)
    loaded = _policy(settings["policy"], settings["n_exec"], policies)
    config = CollectConfig.from_identity(settings, workers=1)
    decisions = _read(table.with_name(table.name.replace(".episodes.", ".decisions.")), None)
    what = f"{table.name.split('.')[0]}: episode {item.task} seed {item.seed} under {item.condition}"
    with tempfile.TemporaryDirectory(prefix="fabrivla-recollect-") as scratch:
        run_plan(RunPlan([item]), Path(scratch) / "run", loaded, config, progress=progress, say=lambda *a, **k: None)
        buffer = RunBuffer(Path(scratch) / "run")
        fresh_episodes, fresh_decisions = buffer.episodes_frame(), compact(buffer.decisions_frame())
    old = episodes[episodes["item"] == committed["item"]]
    old_d = decisions[decisions["item"] == committed["item"]].sort_values("decision").reset_index(drop=True)
    new_d = fresh_decisions.sort_values("decision").reset_index(drop=True)
    problems = rows_differ(old_d.head(1), new_d.head(1), FIRST_COLUMNS, f"the first decision of the {what}")
    shared = _shared_prefix(old_d, new_d)
    if shared < min(FIRST_K, len(old_d), len(new_d)):
        column = next(c for c in STATE_COLUMNS if c in old_d)
        problems.append(
            f"the {what} left the committed trajectory at decision {shared}: its {column} differs by more "
            f"than {STATE_ATOL:g} (float noise stays far below that in the first {FIRST_K} decisions)"
        )
    problems += rows_differ(old_d.head(shared), new_d.head(shared), STEP_COLUMNS, f"the decisions of the {what}")
    if shared == len(old_d) == len(new_d):  # the same trajectory throughout: the same episode
        problems += rows_differ(old, fresh_episodes, EPISODE_COLUMNS, what)
    elif say is not None and not problems:
        say(
            f"{what}: the same trajectory for {shared} decisions, then float noise took it elsewhere; outcome not compared"
        )
    return problems


def _shared_prefix(old, new) -> int:
    """How many leading decisions the two collections of an episode share: their simulator states within
    :data:`STATE_ATOL` (without a state column: all of them, compared row by row)."""
    import numpy as np

    column = next((c for c in STATE_COLUMNS if c in old and c in new), None)
    n = min(len(old), len(new))
    if column is None or n == 0:
        return n
    a, b = (np.stack([np.asarray(v, dtype=float).ravel() for v in t[column].head(n)]) for t in (old, new))
    agree = np.all(np.abs(a - b) <= STATE_ATOL, axis=1)
    return n if agree.all() else int(np.argmin(agree))


def _policy(label: str, n_exec: int, loaded: dict):
    """The policy (and JCAC set) a run's label names, loaded once per study check (``loaded``)."""
    from fabrivla_rl.policies.loading import load_collection_policy, policy_from_label

    if (label, n_exec) not in loaded:
        loaded[label, n_exec] = load_collection_policy(n_exec=n_exec, **policy_from_label(label))
    return loaded[label, n_exec]


def _exists(spec: str) -> bool:
    from fabrivla_rl.artifacts import is_artifact, resolve
    from fabrivla_rl.policies.loading import BUILT_IN_POLICIES

    return spec in BUILT_IN_POLICIES or (is_artifact(spec) and resolve(spec).exists()) or Path(spec).is_dir()


def rows_differ(old, new, columns, what: str) -> list[str]:
    """One line naming the first column where two tables' rows differ (empty: they agree)."""
    import numpy as np

    if len(old) != len(new):
        return [f"{what}: {len(new)} rows re-collected, {len(old)} committed"]
    for column in columns:
        if column not in old or column not in new:
            continue
        a, b = old[column].to_numpy(), new[column].to_numpy()
        if a.dtype.kind == "f" or b.dtype.kind == "f":
            a, b = a.astype(float), b.astype(float)
            same = np.allclose(a, b, rtol=RTOL, atol=ATOL, equal_nan=True)
        else:
            same = [None if x != x else x for x in a] == [None if y != y else y for y in b]
        if not same:
            return [f"{what}: {column} re-collected {b.tolist()[:5]}, committed {a.tolist()[:5]}"]
    return []


def recollect_problems(entry, out: Path, say=None) -> list[str]:
    """One line per study entry whose re-collected episodes differ from its committed tables."""
    if entry.command[:1] != ["study"] or not (out / "tables").is_dir():
        return []
    found, skipped = recollect_study(out, say=say)
    if say is not None:
        for reason in skipped:
            say(f"{entry.name}: not re-collected: {reason}")
    return first_of(entry.name, found)
