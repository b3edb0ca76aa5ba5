"""Counting llvmpipe's render threads of a process (Linux, through /proc)."""

import os

HAS_PROC = os.path.isdir("/proc/self/task")


def llvmpipe_threads(pid: int | str = "self") -> int:
    """Render threads llvmpipe started in process ``pid`` (it names them ``llvmpipe-N``)."""
    names = []
    for task in os.listdir(f"/proc/{pid}/task"):
        try:
            names.append(open(f"/proc/{pid}/task/{task}/comm").read())
        except OSError:  # the thread ended meanwhile
            pass
    return sum(name.startswith("llvmpipe") for name in names)
