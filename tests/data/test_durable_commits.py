"""Durable commits: files, directories and the rename are fsync-ed; a disk that fills up mid-commit
(a file-size limit, RLIMIT_FSIZE, with SIGXFSZ ignored) ends the run in one line, the last committed state intact."""

import json
import os
import subprocess
import sys
from pathlib import Path

from fabrivla_rl.data import RunBuffer, atomic
from fabrivla_rl.data.atomic import commit_directory, verify_directory

ROOT = Path(__file__).resolve().parents[2]


def test_a_commit_fsyncs_every_file_its_directories_and_the_rename(tmp_path, monkeypatch):
    synced = []
    real = os.fsync

    def fsync(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        real(fd)

    monkeypatch.setattr(atomic.os, "fsync", fsync)

    def write(tmp: Path) -> None:
        (tmp / "steps").mkdir(parents=True)
        (tmp / "steps" / "action.memmap").write_bytes(b"\0" * 64)
        (tmp / "meta.json").write_text("{}")

    commit_directory(tmp_path / "episode", write)
    names = [Path(p).name for p in synced]
    tmp = Path(synced[0]).parent.name if "steps" not in synced[0] else Path(synced[0]).parent.parent.name
    assert {"action.memmap", "meta.json", ".digest", "steps"} <= set(names) and tmp.startswith(".tmp-episode-")
    assert synced[-1] == str(tmp_path)  # the directory entry the rename made, last
    assert verify_directory(tmp_path / "episode") is None


SCRIPT = """
import resource, signal, sys
from fabrivla_rl.cli import main
from fabrivla_rl.data import run_buffer

signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # else the kernel kills the process at the limit
commit, done = run_buffer.RunBuffer.commit, []

def full_after_two(self, row, decisions):
    if len(done) == 2:  # the disk fills up before the third episode's commit
        resource.setrlimit(resource.RLIMIT_FSIZE, (512, resource.RLIM_INFINITY))
    commit(self, row, decisions)
    done.append(row.item)

run_buffer.RunBuffer.commit = full_after_two
sys.exit(main(sys.argv[1:]))
"""


def test_a_full_disk_during_a_commit_keeps_what_was_committed_and_ends_in_one_line(tmp_path):
    out = tmp_path / "run"
    args = ["collect", "--tasks", "reach-v3", "--episodes", "4", "--image-size", "32", "--max-steps", "30"]
    args += ["--workers", "1", "--no-progress", "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    result = subprocess.run([sys.executable, "-c", SCRIPT, *args], capture_output=True, text=True, env=env, cwd=ROOT)
    err = [line for line in result.stderr.strip().splitlines() if "WARNING" not in line]
    assert result.returncode == 2, result.stderr[-2000:]
    assert len(err) == 1 and "could not commit" in err[0] and "disk full or a file-size limit" in err[0]
    run = RunBuffer(out)
    assert run.verify() == {} and run.committed() == {0, 1}  # the last committed state, intact
    assert not list((out / "episodes").glob(".tmp-*"))  # nothing partial left to read
    from fabrivla_rl.cli import main

    assert main(args) == 0  # space again: the same command resumes
    assert RunBuffer(out).committed() == {0, 1, 2, 3} and RunBuffer(out).verify() == {}
    assert json.loads((out / "run.json").read_text())


def test_a_checkpoint_swap_cut_between_its_renames_is_undone_before_a_resume(tmp_path):
    """The moment where the old checkpoint is moved aside and the new one not yet in place."""
    ckpt = tmp_path / "checkpoint"

    def write(step):
        return lambda tmp: (tmp.mkdir(), (tmp / "state.json").write_text(json.dumps({"step": step})))

    atomic.replace_checkpoint(ckpt, write(1))
    atomic.replace_checkpoint(ckpt, write(2))
    assert json.loads((ckpt / "state.json").read_text()) == {"step": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint"]  # nothing left beside it
    os.replace(ckpt, tmp_path / ".checkpoint.old")  # killed mid-swap: no checkpoint/ at all
    (tmp_path / ".checkpoint.tmp").mkdir()  # and a half-written new one
    atomic.recover_checkpoint(ckpt)
    assert json.loads((ckpt / "state.json").read_text()) == {"step": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint"]
