"""One writer per output directory: an advisory lock on ``OUT/.writer.lock``, taken before anything is written.

Every command that writes a directory (a run, a demonstration dataset, a decision build, a
training run, a study's output, the demo's folder) holds an exclusive ``flock`` on a file in
it for as long as it writes. A second writer is refused at once with one line naming the
holder (pid, host, command, start time, which the holder writes into the lock file). The
kernel drops the lock when the holder's process ends, however it ends (also on SIGKILL), so
the next writer takes it over without any clean-up; it is told whose lock it took over.
Readers (:class:`~fabrivla_rl.data.RunBuffer`, reports) never take it. Nested writers in one
process (a study that collects into its ``run/``, a demo that runs a study) share the lock of a
directory they both name (it is re-entrant per process).

Examples:
    >>> with exclusive_writer("runs/collect_demo", command="fabrivla-rl collect ...") as took_over:
    ...     pass                      # write; took_over names a dead holder's lock, if any
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import json
import os
import socket
import sys
from pathlib import Path

from fabrivla_rl.errors import DataError

LOCK_FILE = ".writer.lock"
_HELD: dict[Path, list] = {}  # resolved directory -> [file descriptor, depth]


def _holder(command: str | None) -> dict:
    return {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "command": command or " ".join([_program(), *sys.argv[1:]]),
        "started": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
    }


def _program() -> str:
    name = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "python"
    return "fabrivla-rl" if name in ("cli.py", "__main__.py", "fabrivla-rl") else name


def read_holder(root: str | os.PathLike) -> dict | None:
    """What the lock file says about its (last) holder, or ``None``."""
    try:
        return json.loads((Path(root) / LOCK_FILE).read_text() or "null")
    except (OSError, ValueError):
        return None


def describe(holder: dict | None) -> str:
    if not holder:
        return "another process"
    return f"pid {holder['pid']} on {holder['host']} (`{holder['command']}`, started {holder['started']})"


@contextlib.contextmanager
def exclusive_writer(root: str | os.PathLike, command: str | None = None):
    """Hold the writer lock of ``root`` (created) while the block runs; yields the dead holder
    whose lock was taken over (``None`` if the lock was free)."""
    root = Path(root).resolve()
    if root in _HELD:  # this process writes it already (a nested writer)
        _HELD[root][1] += 1
        try:
            yield None
        finally:
            _HELD[root][1] -= 1
        return
    root.mkdir(parents=True, exist_ok=True)
    fd = os.open(root / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise DataError(
            f"{root} is being written by {describe(read_holder(root))}; wait for it to finish or write elsewhere"
        ) from None
    previous = read_holder(root)
    os.ftruncate(fd, 0)
    os.pwrite(fd, json.dumps(_holder(command)).encode(), 0)
    os.fsync(fd)
    _HELD[root] = [fd, 1]
    try:
        yield previous if previous and previous.get("pid") != os.getpid() and not previous.get("released") else None
    finally:
        del _HELD[root]
        try:  # a clean end says so, so that the next writer does not report a take-over
            released = _holder(command) | {"released": True}
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(released).encode(), 0)
        finally:
            os.close(fd)  # drops the lock
