"""Build the decision-level env of the executor contract in one call."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from multiprocessing.connection import wait as connection_wait

import torch
from tensordict import TensorDictBase
from torchrl.envs import Compose, EnvBase, ParallelEnv, Transform, TransformedEnv

from fabrivla_rl import keys
from fabrivla_rl.envs.executor import ChunkExecutor, RecordExecutedAction, check_latency, implements_control_step
from fabrivla_rl.envs.rendering import render_threads_per_worker
from fabrivla_rl.envs.suite import Suite, get_suite
from fabrivla_rl.errors import ConfigurationError


def _adapters(base: EnvBase) -> list[Transform]:
    """What a suite env needs beneath the executor: the executed-action adapter if it writes none."""
    return [] if keys.EXECUTED_ACTION_KEY in base.full_observation_spec.keys() else [RecordExecutedAction()]


def make_control_env(suite: str | Suite, task: str, **env_kwargs) -> EnvBase:
    """One task's base env of ``suite``, reporting ``executed_action`` (adapted if it does not)."""
    base = get_suite(suite).make_env(task, **env_kwargs)
    adapters = _adapters(base)
    return TransformedEnv(base, Compose(*adapters)) if adapters else base


def make_decision_env(
    suite: str | Suite,
    task: str,
    *,
    n_exec: int | None = None,
    control_transforms: Sequence[Transform] = (),
    decision_transforms: Sequence[Transform] = (),
    variable_length: bool = False,
    latency_steps: int = 0,
    concurrent: bool = True,
    **env_kwargs,
) -> TransformedEnv:
    """Suite env -> control-step transforms -> ``ChunkExecutor`` -> decision transforms.

    One ``step`` of the result is one policy decision (``n_exec`` control steps; default:
    the suite's H_e; with ``variable_length`` the input's ``prefix_length`` of them).
    ``latency_steps``, ``concurrent``: the executor's latency budget (see
    :class:`~fabrivla_rl.envs.executor.ChunkExecutor`); ``d > 0`` needs a lean base env and
    no control-step transforms, and is refused otherwise.

    Examples:
        >>> env = make_decision_env("mt50", "reach-v3", n_exec=5, image_size=(64, 64))
        >>> td = env.reset(); td["action"] = torch.zeros(5, 4)
        >>> env.step(td)["next", "executor", "executed_steps"]
        tensor(5)
    """
    suite = get_suite(suite)
    n_exec = suite.embodiment.n_exec if n_exec is None else n_exec
    late = check_latency(latency_steps, n_exec, variable_length=variable_length)
    base = suite.make_env(task, **env_kwargs)
    transforms = [*_adapters(base), *control_transforms]
    if late and (transforms or not implements_control_step(base)):
        base.close()
        beneath = ", ".join(type(t).__name__ for t in transforms)
        what = (
            f"{type(base).__name__} does not implement the lean control-step protocol"
            if not implements_control_step(base)
            else f"control-step transforms sit beneath the executor ({beneath})"
        )
        raise ConfigurationError(
            f"{suite.name}/{task}: latency_steps={latency_steps} runs deferred tails on the "
            f"base env's control_step, and {what}; use latency_steps=0 here"
        )
    executor = ChunkExecutor(
        n_exec, variable_length=variable_length, latency_steps=latency_steps, concurrent=concurrent
    )
    return TransformedEnv(base, Compose(*transforms, executor, *decision_transforms))


class LeanParallelEnv(ParallelEnv):
    """TorchRL's ``ParallelEnv`` with two costs removed that matter on small machines.

    * Shared-memory mode: the parent waits for its workers by spin-polling done flags,
      which takes a core away from the workers it waits for. Here it sleeps on the
      worker pipes. Workers whose envs have text outputs (instructions, error texts)
      send them through the pipe right after raising their flag, so that message wakes
      the parent; other workers are polled, at intervals growing from 0.5 to 2 ms.
      (Polling every 0.5 ms took ~7 % of a core, which the workers lost on 2 cores.)
    * Pipe mode (``use_buffers=False``): every step pickles the whole input TensorDict
      (the last observations, the policy's outputs) to every worker. Here a step sends
      only what the workers' envs read: the action and state keys.

    Results are unchanged; ``benchmarks/bench_collect.py`` measures the difference.
    """

    _POLL_S = (0.0005, 0.002)  # first and longest poll interval, for workers that send nothing
    _BACKSTOP_S = 0.1  # for workers whose pipe message wakes us: look at the flags anyway

    def _wait_for_workers(self, workers_range):
        if not self._use_buffers:
            return super()._wait_for_workers(workers_range)
        flags, index = self._shm_done_flags, self._worker_indices
        waiting, deadline = list(workers_range), time.monotonic() + self.BATCHED_PIPE_TIMEOUT
        messages_follow = bool(self.__dict__.get("_non_tensor_keys"))  # see the class docstring
        poll_s = self._BACKSTOP_S if messages_follow else self._POLL_S[0]
        while True:
            waiting = [i for i in waiting if not flags[index[i]]]
            if not waiting:
                break
            connection_wait([self.parent_channels[i] for i in waiting], timeout=poll_s)
            if not messages_follow:
                poll_s = min(2 * poll_s, self._POLL_S[1])
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"Failed to run all workers within the {self.BATCHED_PIPE_TIMEOUT} sec time "
                    "limit; raise it with the BATCHED_PIPE_TIMEOUT env variable."
                )
            dead = [i for i in waiting if not self._workers[i].is_alive() and not flags[index[i]]]
            if dead:
                try:
                    self._stop_live_workers()
                    self._shutdown_workers()
                finally:
                    raise RuntimeError(f"Cannot proceed, worker {dead[0]} dead.")  # TorchRL's wording
        for i in workers_range:
            flags[index[i]] = 0

    def _stop_live_workers(self, timeout_s: float = 10.0) -> None:
        """Terminate and join the workers still alive once one died.

        TorchRL's own clean-up terminates them, waits 0.1 s and then closes them: on a loaded
        machine a worker is still exiting then and ``close()`` raises ``ValueError``, hiding
        which worker died (measured once in a fresh-clone suite under two test processes).
        """
        alive = [w for w in self._workers if not w._closed and w.is_alive()]
        for worker in alive:
            worker.terminate()
        for worker in alive:
            worker.join(timeout_s)
            if worker.is_alive():
                worker.kill()
                worker.join(timeout_s)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self._use_buffers:
            # via __dict__: ParallelEnv forwards unknown attributes to its workers
            read = self.__dict__.get("_keys_workers_read")
            if read is None:
                read = [*self.full_action_spec.keys(True, True), *self.full_state_spec.keys(True, True), "_step"]
                self.__dict__["_keys_workers_read"] = read
            tensordict = tensordict.select(*read, strict=False)
        return super()._step(tensordict)


def make_parallel_env(num_workers: int, make_env: Callable[[], EnvBase], **parallel_kwargs) -> ParallelEnv:
    """A :class:`LeanParallelEnv` of ``num_workers`` copies of ``make_env`` (spawned processes).

    Choices that matter on small machines (measured in ``benchmarks/bench_env.py`` and
    ``benchmarks/bench_collect.py``):

    * software rendering starts one thread per core in every process; each worker gets
      its share instead (:func:`~fabrivla_rl.envs.rendering.render_threads_per_worker`),
      while this process keeps all of its own (it renders at full speed afterwards);
    * shared-memory buffers (the default; ``use_buffers=False`` sends pickled
      TensorDicts through pipes instead), with a parent that sleeps while it waits;
    * this process keeps its torch thread count (ParallelEnv changes it otherwise).

    Text entries (instructions, error messages) travel beside the buffers; TorchRL's
    shared-memory workers can write them only at the root of a TensorDict, so envs that
    run here keep their text keys top-level.
    """
    parallel_kwargs.setdefault("use_buffers", True)
    # ParallelEnv would lower this process's torch threads by one per worker (and raise them
    # again on close); the caller's setting stays in force instead
    parallel_kwargs.setdefault("num_threads", torch.get_num_threads())
    if num_workers < 1:
        raise ConfigurationError(f"num_workers must be >= 1, got {num_workers}")
    # built outside the block: ParallelEnv builds one env here for its specs, and llvmpipe
    # fixes this process's render threads when the process creates its first GL context
    env = LeanParallelEnv(num_workers, make_env, mp_start_method="spawn", **parallel_kwargs)
    with render_threads_per_worker(num_workers):
        env.start()  # spawns the workers, which inherit their share
    return env
