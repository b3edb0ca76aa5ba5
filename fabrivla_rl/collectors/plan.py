"""The run plan: every episode a collection will run, listed explicitly and saved with it.

A plan is tasks x splits x seeds x conditions, enumerated task-major so that a worker
claiming items in order mostly stays on one task (and keeps its simulator warm). Each
item fixes everything that determines its episode: the layout seed, the condition and
the noise seed of its policy queries. Which worker runs it does not matter, so buffers
are identical for any number of workers.

Noise is seeded per (episode, decision) by :func:`decision_noise_seed`. The episode part
depends on (task, seed) but not on the condition, so the nominal and the perturbed runs
of one layout see the same sampling noise (common random numbers for paired studies).
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from fabrivla_rl.envs.conditions import check_condition
from fabrivla_rl.envs.mt50 import check_task
from fabrivla_rl.envs.seeds import split_range
from fabrivla_rl.errors import ConfigurationError, DataError

PLAN_VERSION = 1
_NOISE_MODULUS = 2**62


@dataclass(frozen=True)
class PlanItem:
    """One episode of the plan; ``item`` is its index in the plan and its id in the buffers."""

    item: int
    task: str
    split: str
    episode: int  # index within the split
    seed: int  # layout seed (a pure function of split and episode)
    condition: str = "nominal"

    @property
    def noise_seed(self) -> int:
        return zlib.crc32(f"{self.task}/{self.seed}".encode())


def decision_noise_seed(episode_noise_seed: int, decision: int) -> int:
    """The seed of the policy's sampling noise at one decision of one episode."""
    return (episode_noise_seed * 1_000_003 + decision) % _NOISE_MODULUS


class RunPlan(Sequence[PlanItem]):
    """An ordered, validated list of :class:`PlanItem`."""

    def __init__(self, items: Iterable[PlanItem]):
        self.items = tuple(items)
        for i, it in enumerate(self.items):
            if it.item != i:
                raise ConfigurationError(f"plan item {i} carries id {it.item}; ids must be 0..n-1 in order")
        keys = [(it.task, it.seed, it.condition) for it in self.items]
        if len(set(keys)) != len(keys):
            raise ConfigurationError("the plan lists the same (task, seed, condition) twice")

    @classmethod
    def build(
        cls, tasks: Sequence[str], episodes: int, *, splits: Sequence[str] = ("eval",),
        conditions: Sequence[str] = ("nominal",), first_episode: int = 0,
    ) -> "RunPlan":  # fmt: skip
        """tasks x splits x episodes x conditions, task-major."""
        if episodes < 1:
            raise ConfigurationError(f"episodes per task must be >= 1, got {episodes}")
        if not tasks:
            raise ConfigurationError("the plan needs at least one task")
        conditions = [check_condition(c) for c in conditions]
        items = []
        for task in tasks:
            check_task(task)
            for split in splits:
                seeds = split_range(split)
                for episode in range(first_episode, first_episode + episodes):
                    for condition in conditions:
                        items.append(PlanItem(len(items), task, seeds.split, episode, seeds.seed(episode), condition))
        return cls(items)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index):
        return self.items[index]

    @property
    def conditions(self) -> list[str]:
        """The plan's conditions in order of first appearance (decision rows store their index)."""
        return list(dict.fromkeys(it.condition for it in self.items))

    def to_json(self) -> dict:
        return {"version": PLAN_VERSION, "items": [asdict(it) for it in self.items]}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1))

    @classmethod
    def load(cls, path: str | Path) -> "RunPlan":
        try:
            raw = json.loads(Path(path).read_text())
            if raw.get("version") != PLAN_VERSION:
                raise DataError(f"{path}: plan version {raw.get('version')}, expected {PLAN_VERSION}")
            items = [PlanItem(**it) for it in raw["items"]]
        except (OSError, ValueError, TypeError, KeyError) as err:
            raise DataError(f"cannot read run plan {path}: {err}") from err
        for it in items:
            check_task(it.task)
            check_condition(it.condition)
            if it.seed != split_range(it.split).seed(it.episode):
                raise DataError(f"{path}: item {it.item} has seed {it.seed}, not episode {it.episode} of {it.split}")
        return cls(items)

    def __eq__(self, other) -> bool:
        return isinstance(other, RunPlan) and self.items == other.items
