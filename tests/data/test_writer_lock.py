"""One writer per run directory: a second writer is refused naming the holder; a killed holder's lock is taken over."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fabrivla_rl.cli import main
from fabrivla_rl.data import RunBuffer
from fabrivla_rl.data.writer_lock import LOCK_FILE, exclusive_writer, read_holder
from fabrivla_rl.errors import DataError

ROOT = Path(__file__).resolve().parents[2]


def _hold(path: Path) -> subprocess.Popen:
    """Another process holding the writer lock of ``path`` until killed."""
    code = (
        "import sys, time\n"
        "from fabrivla_rl.data.writer_lock import exclusive_writer\n"
        f"with exclusive_writer({str(path)!r}, command='holder test'):\n"
        "    print('held', flush=True)\n"
        "    time.sleep(600)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_a_second_writer_is_refused_naming_the_holder_and_a_killed_holders_lock_is_taken_over(tmp_path):
    proc = _hold(tmp_path / "run")
    try:
        with pytest.raises(DataError) as err, exclusive_writer(tmp_path / "run"):
            pass
        message = str(err.value)
        assert "\n" not in message and f"pid {proc.pid}" in message and "holder test" in message
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    with exclusive_writer(tmp_path / "run") as took_over:  # the kernel dropped the dead holder's lock
        assert took_over["pid"] == proc.pid
        assert read_holder(tmp_path / "run")["pid"] == os.getpid()
        with exclusive_writer(tmp_path / "run") as nested:  # re-entrant in one process (a study's run/)
            assert nested is None
    with exclusive_writer(tmp_path / "run") as after_clean_end:
        assert after_clean_end is None  # a clean end is not a take-over


COLLECT = ["collect", "--tasks", "reach-v3", "--episodes", "20", "--image-size", "32", "--max-steps", "100"]


def test_a_second_collect_on_a_busy_run_is_refused_in_one_line_then_resumes_after_the_holder_is_killed(
    tmp_path, capsys
):
    out = tmp_path / "run"
    args = [*COLLECT, "--workers", "1", "--no-progress", "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "fabrivla_rl.cli", *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.time() + 120
        while time.time() < deadline and (read_holder(out) or {}).get("pid") != proc.pid:  # it holds the lock
            time.sleep(0.1)
        assert proc.poll() is None and not read_holder(out).get("released")
        assert main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"pid {proc.pid}" in err[0] and "fabrivla-rl collect" in err[0]
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert main(args) == 0  # the lock of the killed holder is taken over; the run resumes
    run = RunBuffer(out)
    assert run.verify() == {} and sorted(r.item for r in run.episode_rows()) == list(range(20))
    assert json.loads((out / LOCK_FILE).read_text())["released"]
