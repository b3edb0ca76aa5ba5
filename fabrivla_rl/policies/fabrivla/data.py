"""Training samples from demonstration datasets: (frames, state, instruction, action chunk).

A sample is a demonstration step that has a stored frame. Its target chunk is the next H
actions; chunks that run past the end of the demonstration repeat its last action and
flag those steps in ``action_is_pad`` (TorchRL's convention), so the loss skips them.
By default the target is the action the simulator executed (clipped); ``action_source=
"raw"`` takes the expert's raw output instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from fabrivla_rl.errors import ConfigurationError, DataError

if TYPE_CHECKING:  # the policy code does not need the storage package at import time
    from fabrivla_rl.data.demo_dataset import DemoDataset


@dataclass
class ChunkSamples:
    frames: torch.Tensor  # (N, V, 3, h, w) uint8
    state: torch.Tensor  # (N, state_dim)
    actions: torch.Tensor  # (N, H, d)
    action_is_pad: torch.Tensor  # (N, H) bool
    task_index: torch.Tensor  # (N,) into ``tasks``
    episode_seed: torch.Tensor  # (N,)
    tasks: tuple[str, ...] = ()  # the dataset's task table
    task_instructions: tuple[str, ...] = ()  # one per entry of ``tasks``

    def __len__(self) -> int:
        return self.frames.shape[0]

    def instructions(self, index: torch.Tensor) -> list[str]:
        return [self.task_instructions[i] for i in self.task_index[index].tolist()]

    def task_names(self) -> list[str]:
        """The tasks present, in task-table order."""
        return [self.tasks[i] for i in sorted(self.task_index.unique().tolist())]

    def all_actions(self) -> torch.Tensor:
        return self.actions[~self.action_is_pad]


def chunk_targets(actions: torch.Tensor, start: int, horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``actions[start:start+H]``, padded with the last action, and its pad mask."""
    length = actions.shape[0]
    idx = torch.arange(start, start + horizon)
    pad = idx >= length
    return actions[idx.clamp(max=length - 1)], pad


def build_samples(
    dataset: DemoDataset,
    horizon: int,
    cameras: tuple[str, ...],
    state_dim: int,
    action_source: str = "executed",
    tasks: list[str] | None = None,
) -> ChunkSamples:
    if action_source not in ("executed", "raw"):
        raise ConfigurationError(f"action_source must be 'executed' or 'raw', got {action_source!r}")
    key = "action" if action_source == "executed" else "raw_action"
    out = {k: [] for k in ("frames", "state", "actions", "pad", "task", "seed")}
    for record, steps, frames in dataset.episodes():
        if tasks is not None and record.task not in tasks:
            continue
        missing = [c for c in cameras if ("image", c) not in frames.keys(include_nested=True)]
        if missing:
            raise DataError(f"{dataset.root}: episode {record.task}/{record.seed} has no frames for {missing}")
        actions = steps[key]
        images = torch.stack([frames["image", c] for c in cameras], dim=1)
        for t in steps["has_frame"].nonzero().flatten().tolist():
            chunk, pad = chunk_targets(actions, t, horizon)
            out["frames"].append(images[int(steps["frame_index"][t])])
            out["state"].append(steps["observation", "state"][t, :state_dim])
            out["actions"].append(chunk)
            out["pad"].append(pad)
            out["task"].append(record.task)
            out["seed"].append(record.seed)
    if not out["frames"]:
        raise DataError(f"{dataset.root} holds no training samples for these tasks")
    from fabrivla_rl.envs.suite import get_suite

    suite, table = get_suite(dataset.suite), dataset.tasks
    return ChunkSamples(
        frames=torch.stack(out["frames"]),
        state=torch.stack(out["state"]).float(),
        actions=torch.stack(out["actions"]).float(),
        action_is_pad=torch.stack(out["pad"]),
        task_index=torch.tensor([table.index(t) for t in out["task"]]),
        episode_seed=torch.tensor(out["seed"]),
        tasks=tuple(table),
        task_instructions=tuple(suite.instructions[t] for t in table),
    )


def concat_samples(parts: list[ChunkSamples], state_dim: int) -> ChunkSamples:
    """Samples of one suite's datasets (demonstrations, DAgger labels) as one set; states cut to ``state_dim``."""
    if len({p.tasks for p in parts}) != 1 or len({p.actions.shape[1:] for p in parts}) != 1:
        raise DataError("cannot join training samples of different task tables or chunk shapes")
    if len({p.frames.shape[1:] for p in parts}) != 1:
        shapes = sorted({tuple(p.frames.shape[1:]) for p in parts})
        raise DataError(f"cannot join training samples with different frames (views, channels, size): {shapes}")
    return ChunkSamples(
        frames=torch.cat([p.frames for p in parts]),
        state=torch.cat([p.state[:, :state_dim] for p in parts]),
        actions=torch.cat([p.actions for p in parts]),
        action_is_pad=torch.cat([p.action_is_pad for p in parts]),
        task_index=torch.cat([p.task_index for p in parts]),
        episode_seed=torch.cat([p.episode_seed for p in parts]),
        tasks=parts[0].tasks,
        task_instructions=parts[0].task_instructions,
    )
