"""Counting llvmpipe's render threads of a process (Linux, through /proc), in fresh processes."""

import concurrent.futures
import multiprocessing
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


def descendant_pids() -> list[int]:
    """This process's descendants (a local Ray instance starts its workers through its raylet)."""
    parents = {}
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            parents[int(entry)] = int(open(f"/proc/{entry}/stat").read().rsplit(")", 1)[1].split()[1])
        except OSError:
            continue
    found, frontier = [], [os.getpid()]
    while frontier:
        children = [pid for pid, parent in parents.items() if parent in frontier]
        found += children
        frontier = children
    return found


def in_fresh_process(fn, *args):
    """``fn(*args)`` in a newly spawned process (one with no GL context yet)."""
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(fn, *args).result()
