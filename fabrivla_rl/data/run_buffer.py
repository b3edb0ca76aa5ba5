"""On-disk buffers of a closed-loop run: a decision table and an episode table.

Layout (schema :data:`SCHEMA_VERSION`)::

    <root>/run.json                       schema version, the run's settings
    <root>/plan.json                      the run plan (every item, explicitly)
    <root>/episodes/<item>/episode.json   one episode row (see :class:`EpisodeRow`)
    <root>/episodes/<item>/decisions/     TensorDict memmap, batch [decisions of the episode]
    <root>/videos/<item>.mp4              with ``--video``: one frame per decision

An episode directory is written whole into a temporary sibling and renamed into place,
so a run killed at any moment (Ctrl-C, SIGKILL) leaves only complete episodes, and
resuming runs exactly the plan items that have no directory. Why not one shared
``LazyMemmapStorage``: it keeps its length in memory until ``dumps()`` — a killed run
would leave rows of half-finished episodes and no record of where the good ones end.
:meth:`RunBuffer.replay_buffer` loads the decisions into a TorchRL replay buffer.

``run.json`` carries the suite reference and its task table (``task_index`` in the
decision rows indexes it) and the conditions (``condition_index``). Decision rows: see
:mod:`fabrivla_rl.data.decision_table`. One run holds one suite.

Resuming verifies each committed episode against the digest written at its commit
(:meth:`RunBuffer.verify`); corrupt ones are moved aside and rerun.

Examples:
    >>> run = RunBuffer("runs/collect_demo")
    >>> decisions, episodes = run.decisions(), run.episodes()       # TensorDicts
    >>> df = run.decisions_frame()                                  # pandas, with task names
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import torch
from tensordict import TensorDict

from fabrivla_rl.data.atomic import (
    commit_directory,
    quarantine_corrupt,
    read_record,
    read_versioned_json,
    remove_partial_writes,
    settings_changes,
    write_json_atomic,
)
from fabrivla_rl.data.decision_table import CONDITION_INDEX, TASK_INDEX, THUMBNAIL, TIMING_COLUMNS
from fabrivla_rl.data.plan import RunPlan
from fabrivla_rl.errors import DataError

SCHEMA_VERSION = 2
__all__ = ["EpisodeRow", "RunBuffer", "SCHEMA_VERSION", "TIMING_COLUMNS"]


@dataclass(frozen=True)
class EpisodeRow:
    """One row of the episode table (``episode.json``)."""

    item: int
    suite: str
    task: str
    split: str
    episode: int
    seed: int
    condition: str
    success: bool
    first_success_step: int | None
    length: int  # control steps executed
    decisions: int
    max_radius: float | None  # over the episode (None without JCAC)
    max_radius_first_k: float | None  # over its first k decisions
    first_k: int
    constraint_events: int | None  # None: the suite has no constraint events
    failed: bool  # the episode could not run to its end
    error: str | None
    constraint_onsets: list[int] | None = None  # per (hazard, kind) slot: first control step, -1 never

    @classmethod
    def from_json(cls, path: Path) -> EpisodeRow:
        return read_record(cls, path, "episode row")


class RunBuffer:
    """Writer and reader of one run directory (see the module docstring for the layout).

    Examples:
        >>> run = RunBuffer("runs/collect_demo")
        >>> run.record()["suite"], len(run.episode_rows())
        ('mt50', 10)
        >>> run.decisions_frame().groupby("task")["max_radius"].mean()
        >>> batch = run.replay_buffer().sample(256)
    """

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    # -- set-up ------------------------------------------------------------------
    def init(self, settings: dict, plan: RunPlan, tasks: list[str]) -> None:
        """Create the run, or check that an existing one has the same settings and plan.

        ``tasks``: the suite's task table (decision rows store indices into it).
        """
        self.check_resumable(settings, plan)
        self.root.mkdir(parents=True, exist_ok=True)
        if not (self.root / "run.json").exists():
            plan.save(self.root / "plan.json")
            meta = {
                "schema_version": SCHEMA_VERSION,
                "settings": settings,
                "conditions": plan.conditions,
                "suite": plan.suite,
                "tasks": list(tasks),
            }
            write_json_atomic(self.root / "run.json", meta)
        remove_partial_writes(self.root, "episodes/.tmp-*")

    def check_resumable(self, settings: dict, plan: RunPlan) -> None:
        """Refuse (reading only) to resume an existing run under other settings or another plan."""
        if (self.root / "run.json").exists():
            detail = settings_changes(self.settings(), settings)
            if detail:
                raise DataError(f"{self.root} holds a run with other settings ({detail}); use a new output directory")
            if self.plan() != plan:
                raise DataError(f"{self.root} holds a run of another plan; use a new output directory")

    def record(self) -> dict:
        """``run.json``: schema version, settings, suite, task table, conditions."""
        missing = f"{self.root} is not a run directory (no run.json)"
        return read_versioned_json(self.root / "run.json", SCHEMA_VERSION, missing, "run record")

    def settings(self) -> dict:
        return self.record()["settings"]

    @property
    def tasks(self) -> list[str]:
        """The task table that ``task_index`` indexes."""
        return self.record()["tasks"]

    def plan(self) -> RunPlan:
        return RunPlan.load(self.root / "plan.json")

    # -- writing -----------------------------------------------------------------
    def _episode_dir(self, item: int) -> Path:
        return self.root / "episodes" / f"{item:06d}"

    def committed(self) -> set[int]:
        """Ids of the plan items whose episodes are on disk (a directory listing; see :meth:`verify`)."""
        return {int(p.name) for p in (self.root / "episodes").glob("[0-9]*") if p.is_dir()}

    def verify(self) -> dict[int, str]:
        """Check every committed episode against its commit digest; move corrupt ones aside.

        Returns ``item -> what was wrong`` for the episodes moved aside (they count as not
        done, so a resume reruns them).
        """
        corrupt = quarantine_corrupt(self._episode_dir(item) for item in sorted(self.committed()))
        return {int(path.name): problem for path, problem in corrupt.items()}

    def commit(self, row: EpisodeRow, decisions: TensorDict) -> None:
        """Write one episode (its row and its decision rows) atomically."""
        if len(decisions) != row.decisions:
            raise DataError(f"episode {row.item}: {len(decisions)} decision rows but the row says {row.decisions}")

        def write(tmp: Path) -> None:
            decisions.memmap(tmp / "decisions")
            (tmp / "episode.json").write_text(json.dumps(asdict(row), indent=2, sort_keys=True))

        commit_directory(self._episode_dir(row.item), write)

    # -- reading -----------------------------------------------------------------
    def episode_rows(self) -> list[EpisodeRow]:
        self.settings()
        return [EpisodeRow.from_json(p / "episode.json") for p in sorted((self.root / "episodes").glob("[0-9]*"))]

    def episode_decisions(self, item: int) -> TensorDict:
        path = self._episode_dir(item) / "decisions"
        try:
            return TensorDict.load_memmap(path)
        except Exception as err:
            raise DataError(f"corrupt decision shard {path}: {err}") from err

    def decisions(self) -> TensorDict:
        """Every decision row, ordered by (item, decision), in memory."""
        parts = [self.episode_decisions(r.item).to_tensordict() for r in self.episode_rows() if r.decisions]
        if not parts:
            raise DataError(f"{self.root} holds no decisions")
        return torch.cat(parts)

    def episodes(self) -> TensorDict:
        """The numeric columns of the episode table (strings are in :meth:`episodes_frame`)."""
        rows = self.episode_rows()
        if not rows:
            raise DataError(f"{self.root} holds no episodes")

        def column(name, fill=-1):  # None (absent) becomes ``fill``
            return torch.tensor([fill if getattr(r, name) is None else getattr(r, name) for r in rows])

        nan = float("nan")
        plain = ("item", "seed", "episode", "success", "length", "decisions", "failed")
        columns = {name: column(name) for name in plain}
        columns |= {
            "first_success_step": column("first_success_step"),
            "max_radius": column("max_radius", fill=nan),
            "max_radius_first_k": column("max_radius_first_k", fill=nan),
            "constraint_events": column("constraint_events"),
        }
        return TensorDict(columns, batch_size=[len(rows)])

    def episodes_frame(self):
        """The episode table as a pandas DataFrame, one row per episode."""
        import pandas as pd

        return pd.DataFrame([asdict(r) for r in self.episode_rows()], columns=[f.name for f in fields(EpisodeRow)])

    def decisions_frame(self):
        """The decision table as a pandas DataFrame: scalar columns as values, arrays as numpy cells.

        Adds ``task`` and ``condition`` as strings; thumbnails stay in :meth:`decisions`
        (images do not belong in a DataFrame).
        """
        import pandas as pd

        table = self.decisions().exclude(THUMBNAIL)
        record = self.record()
        tasks, conditions = record["tasks"], record["conditions"]
        data = {
            "task": [tasks[i] for i in table[TASK_INDEX].tolist()],
            "condition": [conditions[i] for i in table[CONDITION_INDEX].tolist()],
        }
        for key in table.keys(include_nested=True, leaves_only=True):
            value = table.get(key)
            name = key if isinstance(key, str) else "/".join(key)
            data[name] = value.numpy() if value.ndim == 1 else list(value.numpy())
        return pd.DataFrame(data)

    def replay_buffer(self):
        """The decision rows in a TorchRL replay buffer on memmap storage (for sampling)."""
        from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

        table = self.decisions()
        # columns a run has no source for can be empty per row ((N, 0)); memmap cannot map them
        empty = [k for k, v in table.items(include_nested=True, leaves_only=True) if v.numel() == 0]
        table = table.exclude(*empty)
        buffer = TensorDictReplayBuffer(storage=LazyMemmapStorage(len(table)))
        buffer.extend(table)
        return buffer
