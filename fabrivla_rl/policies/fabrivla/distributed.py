"""Data-parallel training processes launched by ``torchrun``: who am I, and the collectives used.

One process per GPU (or per CPU slot with the gloo backend). Without ``torchrun``
(no ``WORLD_SIZE`` in the environment) everything here is a single process and every
collective is the identity, so the trainer has one code path.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from fabrivla_rl.errors import ConfigurationError


@dataclass(frozen=True)
class Processes:
    """This process's place among the training processes.

    Examples:
        >>> procs = Processes.start(torch.device("cpu"))   # under torchrun: joins the group
        >>> procs.rank, procs.world
        (0, 1)
    """

    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def main(self) -> bool:
        return self.rank == 0

    @classmethod
    def start(cls, device: torch.device) -> Processes:
        """Join the process group ``torchrun`` describes (gloo on CPU, NCCL on CUDA)."""
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world == 1:
            return cls(0, 1, device)
        rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
        if device.type == "cuda":
            if local >= torch.cuda.device_count():
                raise ConfigurationError(
                    f"process {rank} wants GPU {local}: only {torch.cuda.device_count()} visible "
                    "(launch at most one process per GPU)"
                )
            device = torch.device("cuda", local)
            torch.cuda.set_device(device)
        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        return cls(rank, world, device)

    def sum(self, value: torch.Tensor) -> torch.Tensor:
        """The sum of ``value`` over all processes (in place; returned)."""
        if self.world > 1:
            dist.all_reduce(value, op=dist.ReduceOp.SUM)
        return value

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()

    def stop(self) -> None:
        if self.world > 1 and dist.is_initialized():
            dist.destroy_process_group()
