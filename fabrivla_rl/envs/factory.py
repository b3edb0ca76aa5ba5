"""Build the decision-level env of the executor contract in one call."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torchrl.envs import Compose, EnvBase, ParallelEnv, Transform, TransformedEnv

from fabrivla_rl.envs.executor import ChunkExecutor
from fabrivla_rl.envs.metaworld_env import MetaWorldEnv
from fabrivla_rl.envs.rendering import render_threads_per_worker
from fabrivla_rl.errors import ConfigurationError


def make_decision_env(
    task: str,
    *,
    n_exec: int = 5,
    control_transforms: Sequence[Transform] = (),
    decision_transforms: Sequence[Transform] = (),
    **env_kwargs,
) -> TransformedEnv:
    """``MetaWorldEnv`` -> control-step transforms -> ``ChunkExecutor`` -> decision transforms.

    One ``step`` of the result is one policy decision (``n_exec`` control steps).
    """
    base = MetaWorldEnv(task, **env_kwargs)
    return TransformedEnv(
        base, Compose(*control_transforms, ChunkExecutor(n_exec), *decision_transforms)
    )


def make_parallel_env(num_workers: int, make_env: Callable[[], EnvBase], **parallel_kwargs) -> ParallelEnv:
    """``ParallelEnv`` of ``num_workers`` copies of ``make_env`` (spawned processes).

    Two choices matter on small machines (both measured in ``benchmarks/bench_env.py``):

    * software rendering starts one thread per core in every process; each worker gets
      its share instead (:func:`~fabrivla_rl.envs.rendering.render_threads_per_worker`);
    * ParallelEnv's shared-buffer mode makes the parent spin-poll for results, which
      steals a core from the workers; we default to ``use_buffers=False`` (event waits);
    * this process keeps its torch thread count (ParallelEnv changes it otherwise).
    """
    parallel_kwargs.setdefault("use_buffers", False)
    # ParallelEnv would lower this process's torch threads by one per worker (and raise them
    # again on close); the caller's setting stays in force instead
    parallel_kwargs.setdefault("num_threads", torch.get_num_threads())
    if num_workers < 1:
        raise ConfigurationError(f"num_workers must be >= 1, got {num_workers}")
    with render_threads_per_worker(num_workers):
        env = ParallelEnv(num_workers, make_env, mp_start_method="spawn", **parallel_kwargs)
        env.start()
    return env
