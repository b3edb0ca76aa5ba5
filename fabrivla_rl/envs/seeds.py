"""Seed ranges per data split, and the per-(task, seed) layout generator.

Every split owns a disjoint, half-open range of episode seeds; episode ``i`` of a
split uses seed ``start + i``. The layout of an episode (object and goal positions)
is drawn from :func:`layout_rng`, so it depends on ``(task, seed)`` only.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from fabrivla_rl.errors import ConfigurationError


@dataclass(frozen=True)
class SeedRange:
    split: str
    start: int
    stop: int

    def __len__(self) -> int:
        return self.stop - self.start

    def __contains__(self, seed: int) -> bool:
        return self.start <= seed < self.stop

    def seed(self, index: int) -> int:
        if not 0 <= index < len(self):
            raise ConfigurationError(f"episode index {index} is outside split '{self.split}' (0..{len(self) - 1})")
        return self.start + index


#: Split -> seed range. Disjoint by construction (checked in the tests).
SPLITS: dict[str, SeedRange] = {
    r.split: r
    for r in (
        SeedRange("train", 0, 100_000),
        SeedRange("dev", 100_000, 110_000),
        SeedRange("scale_fit", 110_000, 120_000),
        SeedRange("calibration", 120_000, 130_000),
        SeedRange("test", 130_000, 140_000),
        SeedRange("eval", 140_000, 150_000),
    )
}


def split_range(split: str) -> SeedRange:
    """The seed range of ``split`` (``scale-fit`` and ``scale_fit`` both work)."""
    name = split.replace("-", "_")
    if name not in SPLITS:
        raise ConfigurationError(f"unknown split '{split}'; choose one of {', '.join(SPLITS)}")
    return SPLITS[name]


def split_of(seed: int) -> str:
    """The split a seed belongs to."""
    for r in SPLITS.values():
        if seed in r:
            return r.split
    raise ConfigurationError(f"seed {seed} lies in no split range")


def layout_rng(task: str, seed: int) -> np.random.Generator:
    """A fresh generator for the layout of ``(task, seed)``.

    The task enters through a CRC32 of its name, so adding tasks never shifts others.
    """
    if seed < 0:
        raise ConfigurationError(f"episode seeds are non-negative, got {seed}")
    return np.random.default_rng(np.random.SeedSequence([zlib.crc32(task.encode()), seed]))
