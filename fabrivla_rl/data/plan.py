"""The run plan as stored data: every episode a collection runs, listed explicitly.

This module knows the plan's structure (ids, one suite, no duplicates, JSON); whether its
tasks, layouts and conditions are valid is checked by :func:`fabrivla_rl.collectors.plan.check_plan`,
which knows the suites.
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from fabrivla_rl.errors import ConfigurationError, DataError

PLAN_VERSION = 2


@dataclass(frozen=True)
class PlanItem:
    """One episode of the plan; ``item`` is its index in the plan and its id in the buffers.

    ``suite`` is a suite reference (a registered name such as ``"mt50"`` or
    ``"package.module:SUITE"``) and ``seed`` the layout id: a seed for sampled layouts, an
    index into the fixed initial states otherwise.
    """

    item: int
    suite: str
    task: str
    split: str
    episode: int  # index within the split
    seed: int  # layout id (a pure function of split and episode)
    condition: str = "nominal"
    rollout: int = 0  # repeated rollouts of one (task, layout, condition) differ only in policy noise

    @property
    def noise_seed(self) -> int:
        tail = f"/{self.rollout}" if self.rollout else ""  # rollout 0 keeps the seeds of plans before rollouts
        return zlib.crc32(f"{self.task}/{self.seed}{tail}".encode())

    def to_json(self) -> dict:
        raw = asdict(self)
        if not self.rollout:
            del raw["rollout"]  # plans without repeats read and hash as before
        return raw


class RunPlan(Sequence[PlanItem]):
    """An ordered list of :class:`PlanItem` of one suite, with ids ``0..n-1``.

    One run holds one suite: its decision tables have one action width d.
    """

    def __init__(self, items: Iterable[PlanItem]):
        self.items = tuple(items)
        for i, it in enumerate(self.items):
            if it.item != i:
                raise ConfigurationError(f"plan item {i} carries id {it.item}; ids must be 0..n-1 in order")
        keys = [(it.task, it.seed, it.condition, it.rollout) for it in self.items]
        if len(set(keys)) != len(keys):
            raise ConfigurationError("the plan lists the same (task, seed, condition, rollout) twice")
        suites = list(dict.fromkeys(it.suite for it in self.items))
        if len(suites) > 1:
            raise ConfigurationError(f"a run holds one suite (one action width); this plan mixes {', '.join(suites)}")

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index):
        return self.items[index]

    @property
    def suite(self) -> str | None:
        return self.items[0].suite if self.items else None

    @property
    def conditions(self) -> list[str]:
        """The plan's conditions in order of first appearance (decision rows store their index)."""
        return list(dict.fromkeys(it.condition for it in self.items))

    def to_json(self) -> dict:
        return {"version": PLAN_VERSION, "items": [it.to_json() for it in self.items]}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1))

    @classmethod
    def load(cls, path: str | Path) -> RunPlan:
        try:
            raw = json.loads(Path(path).read_text())
            if raw.get("version") == 1:
                raise DataError(
                    f"{path} is a version-1 plan (MT50 only, no suite names); convert its run "
                    f"directory with: fabrivla-rl migrate {Path(path).parent}"
                )
            if raw.get("version") != PLAN_VERSION:
                raise DataError(f"{path}: plan version {raw.get('version')}, expected {PLAN_VERSION}")
            items = [PlanItem(**it) for it in raw["items"]]
        except (OSError, ValueError, TypeError, KeyError) as err:
            raise DataError(f"cannot read run plan {path}: {err}") from err
        try:
            return cls(items)
        except ConfigurationError as err:
            raise DataError(f"{path}: {err}") from None

    def __eq__(self, other) -> bool:
        return isinstance(other, RunPlan) and self.items == other.items
