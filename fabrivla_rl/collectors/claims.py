"""Who runs which plan item: workers claim the next unclaimed item at every reset.

Two boards with one method, ``claim() -> int | None`` (``None`` once the plan is
exhausted). Both are picklable, so they travel to spawned or remote workers inside the
env constructor.

* :class:`FileClaimBoard`: one file per claimed item, created with ``O_EXCL`` in the run
  directory; any processes sharing that filesystem (local workers, a one-machine Ray
  instance) can claim from it, with no server.
* :class:`RayClaimBoard`: a Ray actor hands out items; for Ray clusters whose nodes do
  not share a filesystem.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path


class FileClaimBoard:
    """Claims through exclusive file creation in ``<root>``; ``reset`` lists the pending items."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self._pending: list[int] | None = None
        self._cursor = 0

    def reset(self, pending: list[int]) -> None:
        """(Driver side) start a fresh board over ``pending`` item ids, in order."""
        self._pending, self._cursor = None, 0
        shutil.rmtree(self.root, ignore_errors=True)
        (self.root / "claimed").mkdir(parents=True)
        (self.root / "pending.json").write_text(json.dumps(pending))

    def claim(self) -> int | None:
        if self._pending is None:
            self._pending = json.loads((self.root / "pending.json").read_text())
        while self._cursor < len(self._pending):
            item = self._pending[self._cursor]
            self._cursor += 1
            try:
                os.close(os.open(self.root / "claimed" / str(item), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
                return item
            except FileExistsError:
                continue
        return None

    def claimed(self) -> set[int]:
        """(Driver side) the items claimed so far."""
        return {int(p.name) for p in (self.root / "claimed").iterdir()}

    def __getstate__(self):
        return {"root": self.root, "_pending": None, "_cursor": 0}


class _Queue:
    def __init__(self, pending: list[int]):
        self.pending = list(pending)
        self.cursor = 0

    def claim(self) -> int | None:
        if self.cursor >= len(self.pending):
            return None
        self.cursor += 1
        return self.pending[self.cursor - 1]

    def claimed(self) -> list[int]:
        return self.pending[: self.cursor]


class RayClaimBoard:
    """Claims through a Ray actor (created by the driver, after ``ray.init``)."""

    def __init__(self, pending: list[int]):
        import ray

        self._actor = ray.remote(num_cpus=0)(_Queue).remote(pending)

    def claim(self) -> int | None:
        import ray

        return ray.get(self._actor.claim.remote())

    def claimed(self) -> set[int]:
        import ray

        return set(ray.get(self._actor.claimed.remote()))
