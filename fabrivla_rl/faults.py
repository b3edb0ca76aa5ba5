"""Named fault-injection sites: where the chaos harness SIGKILLs a long command.

A site is a line in the code that calls :func:`reach` with its name. Nothing happens unless
``FABRIVLA_FAULT=<site>@<n>`` is set: then the process that reaches ``<site>`` for the
``n``-th time (counted per process) is killed with SIGKILL — no ``finally`` block, no
``atexit``, no flush — exactly what a power cut or the OOM killer does to the command. A
site in a worker process kills the command's main process first (``FABRIVLA_FAULT_ROOT``,
set by :func:`arm` when the CLI starts), so "killed during a worker's episode" is the
whole command dying, not only a worker (which the collectors already survive).

``benchmarks/chaos.py`` runs every command × site, resumes each with its documented resume
form and compares the result with an uninterrupted run (docs/reliability.md).

Examples:
    >>> from fabrivla_rl.faults import SITES, reach
    >>> reach("commit-temp-written")  # a no-op unless FABRIVLA_FAULT names this site
    >>> sorted(SITES)[:2]
    ['checkpoint-half-written', 'commit-done']
"""

from __future__ import annotations

import os
import signal

from fabrivla_rl.errors import ConfigurationError

#: Every site, with where it is.
SITES: dict[str, str] = {
    "commit-temp-written": "a commit's temporary file or directory is complete and fsync-ed, not yet renamed",
    "commit-renamed": "the rename is done, the directory holding it not yet fsync-ed",
    "commit-done": "the commit is durable; the next piece of work has not started",
    "checkpoint-half-written": "a training checkpoint: weights written, optimiser and RNG state not yet",
    "checkpoint-swapping": "a training checkpoint: the old one moved aside, the new one not yet in place",
    "worker-episode": "a worker is in the middle of an episode, not yet committed (counted per decision of a "
    "closed-loop run, per control step of an expert's episode)",
}

_ENV, _ROOT = "FABRIVLA_FAULT", "FABRIVLA_FAULT_ROOT"
_counts: dict[str, int] = {}


def parse(spec: str) -> tuple[str, int]:
    """``"site@n"`` -> ``(site, n)``; one readable error for anything else."""
    site, _, count = spec.partition("@")
    if site not in SITES:
        raise ConfigurationError(f"{_ENV}: unknown fault site '{site}'; choose one of {', '.join(SITES)}")
    try:
        n = int(count or 1)
    except ValueError:
        n = 0
    if n < 1:
        raise ConfigurationError(f"{_ENV}={spec}: the count after @ must be a whole number >= 1")
    return site, n


def arm() -> None:
    """Called once by the CLI: check ``FABRIVLA_FAULT`` and remember this process as the one to kill."""
    spec = os.environ.get(_ENV)
    if spec:
        parse(spec)
        os.environ.setdefault(_ROOT, str(os.getpid()))


def reach(site: str) -> None:
    """The process reached ``site``: SIGKILL the command if ``FABRIVLA_FAULT`` says so."""
    spec = os.environ.get(_ENV)
    if not spec:
        return
    wanted, n = parse(spec)
    if site != wanted:
        return
    _counts[site] = _counts.get(site, 0) + 1
    if _counts[site] != n:
        return
    root = int(os.environ.get(_ROOT, os.getpid()))
    if root != os.getpid():
        try:
            os.kill(root, signal.SIGKILL)
        except ProcessLookupError:
            pass
    os.kill(os.getpid(), signal.SIGKILL)
