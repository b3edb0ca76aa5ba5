"""One thread budget for every process of a run: torch threads, renderer threads, env workers.

Why a rule at all: on a small machine the pipeline's own processes compete for the cores. A
policy query is a few hundred small kernels per Euler step; an OpenMP team of two splits each of
them and then waits at a barrier for both threads, so when any other process (an env worker,
a renderer, the user's browser) holds one core, every kernel waits for a descheduled thread:
measured here, a query at 2 torch threads beside one busy process took 3.9-7.4x its quiet time,
at 1 thread about 1.05x (``benchmarks/bench_contention.py``, docs/performance.md); quiet, the
second thread bought a one-decision query nothing and a two-decision one 1.2x. So a process that answers policy queries gets one torch
thread; a process that trains (large batched kernels) gets the cores its data workers leave;
each env worker gets one torch thread and its share of the cores for the software renderer.

:func:`budget` makes that choice from the cores this process may use
(``os.sched_getaffinity``) and the run's layout; :func:`applied` puts it in force in this
process and restores what was there. Every command goes through it (nothing else calls
``torch.set_num_threads``), and every run records :meth:`ThreadBudget.record`.

Teams that do form (training's) wait passively: OpenMP's default spins at every barrier, and a
team thread spinning while its partner is descheduled burns the core that partner needs (measured:
training beside one busy process at 4.5x its quiet time spinning, 1.5x passive). Importing the
package sets ``OMP_WAIT_POLICY=PASSIVE`` unless it is set (:func:`passive_waits`; it must precede
torch's import, which starts libgomp).

One option overrides it: the environment variable ``FABRIVLA_THREADS`` — an integer is the torch
thread count of the policy (or training) process; ``legacy`` selects the rule before this one
(that process keeps torch's default, one thread per core), for side-by-side benchmarks.

Examples:
    >>> b = budget("query", env_workers=2, cores=2)
    >>> (b.policy_threads, b.worker_threads, b.render_threads)
    (1, 1, 1)
    >>> budget("train", cores=2).policy_threads
    2
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import asdict, dataclass

#: The override: an integer (torch threads of the policy / training process) or ``legacy``.
OVERRIDE = "FABRIVLA_THREADS"
#: The file a run records its budget in, beside its buffers (never compared: how, not what).
RECORD_FILE = "threads.json"
#: What each layout's main process does (see :func:`budget`).
LAYOUTS = ("query", "policy-in-workers", "train")


@dataclass(frozen=True)
class ThreadBudget:
    """The compute threads of each process of one run.

    Examples:
        >>> budget("policy-in-workers", env_workers=2, cores=4).worker_threads
        2
    """

    layout: str
    cores: int  # the cores this process may run on
    policy_threads: int  # torch intra-op threads of this process (the policy's, or training's)
    env_workers: int  # worker processes that step envs (and, policy-in-workers, run the policy too)
    worker_threads: int  # torch intra-op threads in each worker
    render_threads: int  # LP_NUM_THREADS (llvmpipe) of each rendering worker, or of this process
    rule: str  # "budget", "override" (FABRIVLA_THREADS=N) or "legacy"

    def record(self) -> dict:
        """What a run writes beside its results (its record and report)."""
        return asdict(self)


def usable_cores() -> int:
    """The cores this process may use (its affinity mask; a container's cpuset is one)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def _override() -> str:
    """``FABRIVLA_THREADS`` as given (empty: not set)."""
    return os.environ.get(OVERRIDE, "").strip().lower()


def _torch_default() -> int:
    """torch's own choice (one thread per core, or OMP_NUM_THREADS): the legacy rule."""
    env = os.environ.get("OMP_NUM_THREADS", "")
    return int(env) if env.isdigit() and int(env) > 0 else (os.cpu_count() or 1)


def budget(
    layout: str = "query", env_workers: int = 0, data_workers: int = 0, cores: int | None = None
) -> ThreadBudget:
    """The thread budget of a run whose main process does ``layout``:

    * ``query``: it answers policy queries a few decisions at a time (collect's batched and
      single layouts, eval, the demo, studies, ``serve``): one torch thread; ``env_workers``
      processes step the envs, one torch thread each, sharing the cores for rendering;
    * ``policy-in-workers``: each of ``env_workers`` processes runs its own policy and env (the
      per-env and Ray layouts, expert-state builds, DAgger labelling): each gets its share of the
      cores, this process one thread;
    * ``train``: it trains; ``data_workers`` loader processes take a core each, it the rest.

    The total never exceeds the cores, but for one thread per process where there are more
    processes than cores.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"unknown thread layout {layout!r}; one of {', '.join(LAYOUTS)}")
    n = max(1, cores or usable_cores())
    workers = max(0, int(env_workers))
    share = max(1, n // workers) if workers else n
    policy = max(1, n - max(0, int(data_workers))) if layout == "train" else 1
    worker = share if layout == "policy-in-workers" else 1
    render = share if workers else n
    rule, chosen = "budget", _override()
    if chosen == "legacy":  # the rule before the budget: torch's default where the policy runs
        policy, rule = _torch_default(), "legacy"
    elif chosen:
        if not chosen.isdigit() or int(chosen) < 1:
            from fabrivla_rl.errors import ConfigurationError

            raise ConfigurationError(f"{OVERRIDE}={chosen!r}: give a positive thread count or 'legacy'")
        policy, rule = int(chosen), "override"
    return ThreadBudget(layout, n, policy, workers, worker, render, rule)


def passive_waits() -> None:
    """OpenMP threads that sleep at a barrier instead of spinning (unless ``OMP_WAIT_POLICY`` is set, or
    the legacy rule is asked for). Effective only before torch is imported: the package calls it first."""
    if _override() != "legacy":
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def set_torch_threads(threads: int) -> None:
    """This thread's torch intra-op threads (OpenMP keeps the count per thread: a thread that will
    run the policy, such as ``serve``'s policy thread, calls this itself)."""
    import torch

    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)


@contextlib.contextmanager
def applied(chosen: ThreadBudget) -> Iterator[ThreadBudget]:
    """Put ``chosen``'s torch threads in force in this process while the block runs, and restore
    what was there (TorchRL's collectors change it). Renderer threads are set where workers start
    (:func:`~fabrivla_rl.envs.rendering.render_threads_per_worker`): llvmpipe fixes a process's
    count at its first GL context, and this process keeps all of its own."""
    import torch

    before = torch.get_num_threads()
    set_torch_threads(chosen.policy_threads)
    try:
        yield chosen
    finally:
        set_torch_threads(before)
