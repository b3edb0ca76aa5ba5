"""Pool workers that end with the process that started them.

A ``ProcessPoolExecutor`` worker waits on a queue whose pipe it also holds the writing end of,
so when its parent is SIGKILLed it never reads end-of-file and lives on — holding the
simulator, the policy and the ``multiprocessing`` resource tracker — until someone kills it.
TorchRL's env workers do end (their pipes close); the pools of demonstration, DAgger and
expert-state builds call :func:`exit_with_parent` in their initializer.
"""

from __future__ import annotations

import os
import threading
import time

POLL_S = 0.5


def exit_with_parent(poll_s: float = POLL_S) -> None:
    """Watch the parent from a daemon thread; once it is gone (this process re-parented), exit at once.

    Examples:
        >>> from concurrent.futures import ProcessPoolExecutor
        >>> pool = ProcessPoolExecutor(2, initializer=exit_with_parent)  # doctest: +SKIP
    """
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)  # no cleanup to run: the parent that would read the results is gone

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
