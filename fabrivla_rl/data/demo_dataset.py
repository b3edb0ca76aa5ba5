"""On-disk expert-demonstration datasets: one memmap shard per episode, committed atomically.

Layout (schema version :data:`SCHEMA_VERSION`)::

    <root>/manifest.json                       suite, task table, settings of every episode
    <root>/episodes/<task>/<seed>/meta.json    one successful (or kept) episode
    <root>/episodes/<task>/<seed>/steps/       TensorDict memmap, batch [T]
    <root>/episodes/<task>/<seed>/frames/      TensorDict memmap, batch [F] (every image_stride steps)
    <root>/episodes/<task>/<seed>.skip.json    a discarded (failed) or crashed episode

``steps`` holds, per control step t: ``observation/state`` (what the policy sees before
acting), ``privileged/observation``, ``raw_action`` (the expert's output), ``action``
(what the simulator executed: clipped to [-1, 1]), ``reward``, ``success`` (after the
step), ``terminated``, ``truncated``, the ids ``step``, ``seed``, ``episode`` (index in
the split; the split itself is in ``meta.json``) and ``task_index`` (into the manifest's
task table), and
``frame_index`` (index into ``frames`` of the newest frame at or before t) with
``has_frame``. ``frames`` holds ``step`` and ``image/<camera>`` (uint8, 3xHxW).

Why not one shared ``LazyMemmapStorage``: it keeps its length in memory until
``dumps()``, so a killed run can lose or corrupt what it wrote, and parallel workers
would share one write cursor. Per-episode shards in the same memmap format are written
by one worker each into a temporary directory and renamed into place (atomic on POSIX),
so an interrupted run leaves only complete episodes; resuming checks each committed
episode against the digest written at its commit and reruns the corrupt ones.
:meth:`DemoDataset.replay_buffer` loads them into a TorchRL replay buffer.

Examples:
    >>> data = DemoDataset("runs/demos")
    >>> data.suite, data.tasks[:2]
    ('mt50', ['button-press-v3', 'button-press-topdown-v3'])
    >>> for record, steps, frames in data.episodes(): ...
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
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
from fabrivla_rl.errors import DataError

SCHEMA_VERSION = 2
MANIFEST = "manifest.json"


@dataclass(frozen=True)
class EpisodeRecord:
    """The ``meta.json`` / ``.skip.json`` of one episode."""

    task: str
    seed: int
    split: str
    success: bool
    length: int
    first_success_step: int | None
    kept: bool
    error: str | None = None

    @classmethod
    def from_json(cls, path: Path) -> EpisodeRecord:
        return read_record(cls, path, "episode record")


class DemoDataset:
    """Reader and writer of one dataset directory (see the module docstring for the layout).

    Examples:
        >>> data = DemoDataset("runs/demos")
        >>> steps, frames = data.load_episode("reach-v3", 0)
        >>> steps["action"].shape, frames["image", "corner2"].dtype
        (torch.Size([57, 4]), torch.uint8)
    """

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    # -- manifest --------------------------------------------------------------
    def manifest(self) -> dict:
        missing = f"{self.root} is not a demonstration dataset (no {MANIFEST})"
        return read_versioned_json(self.root / MANIFEST, SCHEMA_VERSION, missing, "manifest")

    @property
    def suite(self) -> str:
        return self.manifest()["suite"]

    @property
    def tasks(self) -> list[str]:
        """The task table that the steps' ``task_index`` indexes."""
        return self.manifest()["tasks"]

    def init(self, settings: dict, suite: str, tasks: list[str]) -> None:
        """Create the dataset, or check that an existing one used the same suite and settings."""
        self.root.mkdir(parents=True, exist_ok=True)
        if (self.root / MANIFEST).exists():
            old = self.manifest()
            detail = settings_changes(old["settings"] | {"suite": old["suite"]}, settings | {"suite": suite})
            if detail:
                raise DataError(f"{self.root} was collected with other settings ({detail}); use a new output directory")
        else:
            manifest = {"schema_version": SCHEMA_VERSION, "suite": suite, "tasks": list(tasks), "settings": settings}
            write_json_atomic(self.root / MANIFEST, manifest)
        remove_partial_writes(self.root, "episodes/*/.tmp-*")

    def verify(self) -> dict[str, str]:
        """Check every kept episode against its commit digest; move corrupt ones aside (rerun on resume)."""
        episodes = sorted(p for p in self.root.glob("episodes/*/[0-9]*") if p.is_dir())
        return {
            f"{path.parent.name}/{int(path.name)}": problem for path, problem in quarantine_corrupt(episodes).items()
        }

    # -- episodes --------------------------------------------------------------
    def _episode_dir(self, task: str, seed: int) -> Path:
        return self.root / "episodes" / task / f"{seed:06d}"

    def _skip_path(self, task: str, seed: int) -> Path:
        return self.root / "episodes" / task / f"{seed:06d}.skip.json"

    def is_done(self, task: str, seed: int) -> bool:
        """Whether ``(task, seed)`` was already collected (kept or discarded)."""
        return self._episode_dir(task, seed).is_dir() or self._skip_path(task, seed).exists()

    def write_episode(self, record: EpisodeRecord, steps: TensorDict | None, frames: TensorDict | None) -> None:
        """Commit one episode atomically: a kept one as a shard, a discarded one as a record."""
        task_dir = self.root / "episodes" / record.task
        task_dir.mkdir(parents=True, exist_ok=True)
        if not record.kept:
            write_json_atomic(self._skip_path(record.task, record.seed), record.__dict__)
            return

        def write(tmp: Path) -> None:
            steps.memmap(tmp / "steps")
            frames.memmap(tmp / "frames")
            (tmp / "meta.json").write_text(json.dumps(record.__dict__, indent=2, sort_keys=True))

        commit_directory(self._episode_dir(record.task, record.seed), write)

    def records(self) -> list[EpisodeRecord]:
        """Every committed episode record, kept and discarded, sorted by (task, seed)."""
        self.manifest()
        out = [EpisodeRecord.from_json(p) for p in self.root.glob("episodes/*/[0-9]*/meta.json")]
        out += [EpisodeRecord.from_json(p) for p in self.root.glob("episodes/*/[0-9]*.skip.json")]
        return sorted(out, key=lambda r: (r.task, r.seed))

    def load_episode(self, task: str, seed: int) -> tuple[TensorDict, TensorDict]:
        """``(steps, frames)`` of one kept episode, memory-mapped."""
        path = self._episode_dir(task, seed)
        if not path.is_dir():
            raise DataError(f"no kept episode for task {task}, seed {seed} in {self.root}")
        try:
            return TensorDict.load_memmap(path / "steps"), TensorDict.load_memmap(path / "frames")
        except Exception as err:  # a truncated or foreign directory
            raise DataError(f"corrupt episode shard {path}: {err}") from err

    def episodes(self) -> Iterator[tuple[EpisodeRecord, TensorDict, TensorDict]]:
        """``(record, steps, frames)`` for every kept episode."""
        for record in self.records():
            if record.kept:
                yield (record, *self.load_episode(record.task, record.seed))

    def replay_buffer(self):
        """All kept steps (without frames) in a TorchRL replay buffer, for sampling."""
        from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

        steps = [s.to_tensordict() for _, s, _ in self.episodes()]
        if not steps:
            raise DataError(f"{self.root} holds no kept episodes")
        data = torch.cat(steps)
        buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(len(data)))
        buffer.extend(data)
        return buffer
