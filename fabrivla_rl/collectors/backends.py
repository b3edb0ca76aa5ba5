"""The collector backends, in one table: which TorchRL collector runs a plan, and where the policy lives.

=========  ==========================================================  =================
backend    collector                                                   policy runs in
=========  ==========================================================  =================
single     ``Collector`` over one plan env                             this process
batched    ``Collector`` over a shared-memory ``ParallelEnv``          this process (one
                                                                       call per step)
per-env    ``MultiSyncCollector``, one plan env per worker process     every worker
ray        ``RayCollector``, one single-env ``Collector`` per worker   every Ray worker
isolated   ``Collector`` over one plan env in its own process          this process
vectorized ``Collector`` over one batched simulator of ``workers``       this process (one
           sub-env slots (:mod:`~fabrivla_rl.collectors.vectorized`)    call per step)
=========  ==========================================================  =================

:func:`choose_backend` picks from a :class:`CollectConfig` (``isolated`` is how
:func:`~fabrivla_rl.collectors.collect` reruns suspects of a worker crash). Where the policy
runs in workers, :class:`PolicySource` sends a picklable factory if it has one, the
module itself if that pickles, and refuses clearly otherwise — callers never choose.
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Callable
from dataclasses import dataclass, replace

from fabrivla_rl.collectors.plan_env import PlanEnvFactory
from fabrivla_rl.collectors.records import TimedPolicy
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.threads import ThreadBudget, budget

RAY_CPUS_PER_WORKER = 1
_COMMON = dict(total_frames=-1, trust_policy=True, use_buffers=False, auto_register_policy_transforms=False)


@dataclass
class _TimedFactory:
    """Builds the policy in the worker and wraps it in :class:`TimedPolicy` (picklable)."""

    build: object

    def __call__(self):
        import fabrivla_rl  # noqa: F401

        return TimedPolicy(self.build())


@dataclass
class PolicySource:
    """The policy of a run: a module for this process and/or a picklable factory for workers."""

    module: object = None
    factory: Callable | None = None

    def __post_init__(self):
        if self.module is None and self.factory is None:
            raise ConfigurationError("give a policy module, a policy factory, or both")

    def local(self):
        return TimedPolicy(self.module if self.module is not None else self.factory())

    def remote(self) -> dict:
        """Collector keyword arguments that put the policy in worker processes."""
        if self.factory is not None:
            return {"policy_factory": _TimedFactory(self.factory)}
        try:
            pickle.dumps(self.module)
        except Exception as err:
            raise ConfigurationError(
                f"this policy cannot be pickled into worker processes ({type(err).__name__}: {err}); "
                "pass a picklable policy_factory as well"
            ) from None
        return {"policy": TimedPolicy(self.module)}


def _single(config, factory, policy: PolicySource):
    from torchrl.collectors import Collector

    return Collector(factory, policy.local(), frames_per_batch=1, **_COMMON)


def _isolated(config, factory, policy: PolicySource):
    from torchrl.collectors import Collector

    from fabrivla_rl.envs.factory import make_parallel_env

    # one env, but in its own process: a hard crash kills the worker, not us
    return Collector(make_parallel_env(1, factory), policy.local(), frames_per_batch=1, **_COMMON)


def _batched(config, factory, policy: PolicySource):
    from torchrl.collectors import Collector

    from fabrivla_rl.envs.factory import make_parallel_env

    env = make_parallel_env(config.workers, factory)
    return Collector(env, policy.local(), frames_per_batch=config.workers, **_COMMON)


def _per_env(config, factory, policy: PolicySource):
    from torchrl.collectors import MultiSyncCollector

    threads = thread_budget(config)
    return MultiSyncCollector(
        [factory] * config.workers,
        frames_per_batch=config.workers,
        cat_results="stack",
        num_threads=threads.policy_threads,
        num_sub_threads=threads.worker_threads,
        **_COMMON,
        **policy.remote(),
    )


def _ray(config, factory, policy: PolicySource):
    from torchrl.collectors import Collector
    from torchrl.collectors.distributed import RayCollector

    # like Ray's own OMP_NUM_THREADS: the renderer stays within the CPUs Ray reserved
    factory = replace(factory, render_threads=RAY_CPUS_PER_WORKER)
    # RayCollector has no endless mode (total_frames=-1 yields nothing): a bound never reached
    return RayCollector(
        [factory] * config.workers,
        frames_per_batch=1,
        total_frames=2**62,
        collector_class=Collector,
        collector_kwargs={"trust_policy": True, "use_buffers": False},
        remote_configs={"num_cpus": RAY_CPUS_PER_WORKER},
        sync=False,
        **policy.remote(),
    )


def _vectorized(config, factory, policy: PolicySource):
    from torchrl.collectors import Collector

    # one env of batch size (slots,): a frame per slot per decision
    return Collector(factory, policy.local(), frames_per_batch=factory.slots, **_COMMON)


#: Backend name -> builder ``(config, plan env factory, policy source) -> TorchRL collector``.
BACKENDS: dict[str, Callable] = {
    "single": _single,
    "batched": _batched,
    "per-env": _per_env,
    "ray": _ray,
    "isolated": _isolated,
    "vectorized": _vectorized,
}


def thread_budget(config) -> ThreadBudget:
    """The :func:`~fabrivla_rl.threads.budget` of a collection: where its policy runs and how many
    worker processes step its envs (by the backend's row in the table above)."""
    backend = choose_backend(config)
    in_workers = backend in ("per-env", "ray")
    workers = {"batched": config.workers, "isolated": 1}.get(backend, config.workers if in_workers else 0)
    return budget("policy-in-workers" if in_workers else "query", env_workers=workers)


def choose_backend(config) -> str:
    """The backend of a :class:`~fabrivla_rl.collectors.CollectConfig`."""
    if config.backend == "ray":
        return "ray"
    if config.layout == "vectorized":  # a batched simulator, even with one slot
        return "vectorized"
    if config.workers == 1:
        return "single"
    return config.layout


def make_collector(config, factory: PlanEnvFactory, policy: PolicySource, backend: str | None = None):
    return BACKENDS[backend or choose_backend(config)](config, factory, policy)


# -- a local Ray instance, reachable from this machine only ----------------------------
_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def start_ray(config) -> bool:
    """Connect to ``config.ray_address`` or start a local instance; True if this call started Ray.

    A local instance listens on loopback only. Ray resolves ``127.0.0.1`` to the machine's
    reachable address (so ``_node_ip_address`` does not help) unless its multi-node mode is
    off (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, read at ``import ray``; the constant is set
    too in case Ray was imported already): then the GCS, raylet, workers and agents bind to
    127.0.0.1. The setting stays in force until :func:`stop_ray`.
    """
    import ray

    if ray.is_initialized():
        return False
    if config.ray_address:
        ray.init(address=config.ray_address)
        return True
    import ray._private.ray_constants as ray_constants

    _restore.update(env=os.environ.get(_LOOPBACK_ENV), constant=ray_constants.ENABLE_RAY_CLUSTER)
    os.environ[_LOOPBACK_ENV] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False
    ray.init(num_cpus=max(2, config.workers), include_dashboard=False)
    return True


_restore: dict = {}


def stop_ray() -> None:
    """Shut down the Ray that :func:`start_ray` started, and undo its loopback setting."""
    import ray

    ray.shutdown()
    if _restore:
        import ray._private.ray_constants as ray_constants

        ray_constants.ENABLE_RAY_CLUSTER = _restore["constant"]
        if _restore["env"] is None:
            os.environ.pop(_LOOPBACK_ENV, None)
        else:
            os.environ[_LOOPBACK_ENV] = _restore["env"]
        _restore.clear()
