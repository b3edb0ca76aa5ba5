"""A pool worker whose parent is SIGKILLed ends by itself (it would otherwise wait on its queue forever)."""

import os
import signal
import subprocess
import sys
import time

import pytest

PARENT = """
import os, sys, time
from concurrent.futures import ProcessPoolExecutor
import multiprocessing as mp
from fabrivla_rl.collectors.orphans import exit_with_parent

if __name__ == "__main__":
    init = exit_with_parent if sys.argv[1] == "watched" else None
    pool = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"), initializer=init)
    print(pool.submit(os.getpid).result(), flush=True)
    time.sleep(60)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("watched", [True, False], ids=["watched", "unwatched"])
def test_a_pool_worker_outlives_a_killed_parent_only_without_the_watch(tmp_path, watched):
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    parent = subprocess.Popen(
        [sys.executable, str(script), "watched" if watched else "plain"], stdout=subprocess.PIPE, text=True
    )
    worker = int(parent.stdout.readline())
    try:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 5
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _alive(worker) is not watched  # the control: without the watch it is still there 5 s later
    finally:
        if _alive(worker):
            os.kill(worker, signal.SIGKILL)
