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

Decision rows (one per policy query; columns whose source is absent hold NaN):

=================  ==========  =====================================================
item, task_index   int64       plan item (episode id) and index into MT50 ``TASKS``
condition_index    int64       index into the plan's conditions (``run.json``)
seed, decision     int64       layout seed; decision index within the episode
step               int64       control steps executed before this decision
prefix             (H_e, d)    the executed prefix Â the policy commanded (env units)
executed           (H_e, d)    what the simulator applied (clipped; 0 after the end)
executed_steps     int64       control steps this decision ran
prefix_success     bool        success raised during this decision
observed_state     (4,)        the proprioceptive state the policy saw
state, context     (D,), (e,)  the policy's normalised padded state and pooled context
sigma, radius      (H_e, d)    JCAC's σ and q̂σ (NaN without JCAC)
max_radius,        float32     max and mean of ``radius``
mean_radius
reference, score   (H_e, d),   reference prefix A* and its score max|A*−Â|/σ, for
                   float32     expert-state decisions (NaN in closed-loop runs)
latency_s          float64     wall time of the policy (+JCAC) call for this row's batch
thumbnail/<cam>    uint8       (3, s, s) downscaled frame the policy saw
=================  ==========  =====================================================

The first seven plus ``prefix``, ``reference``, ``context`` and ``state`` are the
columns of the expert-state decision format of :mod:`fabrivla_rl.policies.jcac.decisions`.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import torch
from tensordict import TensorDict

from fabrivla_rl.collectors.atomic import (
    commit_directory,
    read_record,
    read_versioned_json,
    remove_partial_writes,
    settings_changes,
    write_json_atomic,
)
from fabrivla_rl.collectors.plan import RunPlan
from fabrivla_rl.envs.mt50 import TASKS
from fabrivla_rl.errors import DataError

SCHEMA_VERSION = 1
#: Columns that measure time and so differ between otherwise identical runs.
TIMING_COLUMNS = ("latency_s",)


@dataclass(frozen=True)
class EpisodeRow:
    """One row of the episode table (``episode.json``)."""

    item: int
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

    @classmethod
    def from_json(cls, path: Path) -> "EpisodeRow":
        return read_record(cls, path, "episode row")


class RunBuffer:
    """Writer and reader of one run directory."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    # -- set-up ------------------------------------------------------------------
    def init(self, settings: dict, plan: RunPlan) -> None:
        """Create the run, or check that an existing one has the same settings and plan."""
        self.root.mkdir(parents=True, exist_ok=True)
        if (self.root / "run.json").exists():
            old = self.settings()
            detail = settings_changes(old, settings)
            if detail:
                raise DataError(f"{self.root} holds a run with other settings ({detail}); use a new --out")
            if self.plan() != plan:
                raise DataError(f"{self.root} holds a run of another plan; use a new --out")
        else:
            plan.save(self.root / "plan.json")
            meta = {"schema_version": SCHEMA_VERSION, "settings": settings, "conditions": plan.conditions}
            write_json_atomic(self.root / "run.json", meta)
        remove_partial_writes(self.root, "episodes/.tmp-*")

    def settings(self) -> dict:
        missing = f"{self.root} is not a run directory (no run.json)"
        return read_versioned_json(self.root / "run.json", SCHEMA_VERSION, missing, "run record")["settings"]

    def plan(self) -> RunPlan:
        return RunPlan.load(self.root / "plan.json")

    # -- writing -----------------------------------------------------------------
    def _episode_dir(self, item: int) -> Path:
        return self.root / "episodes" / f"{item:06d}"

    def committed(self) -> set[int]:
        """Ids of the plan items whose episodes are on disk."""
        return {int(p.name) for p in (self.root / "episodes").glob("[0-9]*") if p.is_dir()}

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

        table = self.decisions().exclude("thumbnail")
        conditions = self.plan().conditions
        data = {"task": [TASKS[i] for i in table["task_index"].tolist()],
                "condition": [conditions[i] for i in table["condition_index"].tolist()]}
        for key in table.keys(include_nested=True, leaves_only=True):
            value = table.get(key)
            name = key if isinstance(key, str) else "/".join(key)
            data[name] = value.numpy() if value.ndim == 1 else list(value.numpy())
        return pd.DataFrame(data)

    def replay_buffer(self):
        """The decision rows in a TorchRL replay buffer on memmap storage (for sampling)."""
        from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

        table = self.decisions()
        buffer = TensorDictReplayBuffer(storage=LazyMemmapStorage(len(table)))
        buffer.extend(table)
        return buffer
