"""A user's own runs under ``runs/`` never change the verdict on what is committed: the README's main
job writes ``runs/demo``, and the tests and ``reproduce --check`` run after it in the same checkout.
``reproduce demo --check-run PATH`` compares such a run with the committed one when asked."""

import json
import re
import shutil
import uuid
from pathlib import Path

import pytest

from fabrivla_rl.cli import main
from fabrivla_rl.reproduce import Manifest, check

ROOT = Path(__file__).resolve().parents[2]
MANIFEST = ROOT / "artifacts" / "manifest.json"


def _user_demo(run: Path, change_one_byte: bool) -> Path:
    """A demo folder whose report is the committed one's (``artifacts/demo``), optionally with one
    digit of its closed-loop figures changed: what a demo run on another machine might leave."""
    shutil.copytree(ROOT / "artifacts" / "demo", run / "report")
    if change_one_byte:
        report = run / "report" / "report.json"
        text = report.read_text()
        at = re.search(r'"closed_loop".*?(\d)', text, re.S).start(1)
        report.write_text(text[:at] + str((int(text[at]) + 1) % 10) + text[at + 1 :])
    return run


@pytest.fixture
def user_manifest(tmp_path):
    """The committed manifest with its ``demo`` entry's output at a user's run under this checkout's
    ``runs/`` (a folder of this test's own, so a user's real ``runs/demo`` is left alone); the run
    differs from the recorded one by one byte."""
    run = ROOT / "runs" / f"test-user-demo-{uuid.uuid4().hex[:8]}"
    raw = json.loads(MANIFEST.read_text())
    raw["root"] = str(ROOT)
    raw["entries"]["demo"]["out"] = str(run.relative_to(ROOT))
    path = tmp_path / "manifest.json"
    path.write_text(json.dumps(raw))
    _user_demo(run, change_one_byte=True)
    yield path, run
    shutil.rmtree(run, ignore_errors=True)


def test_a_users_run_under_runs_changes_neither_the_committed_check_nor_reproduce_check(
    user_manifest, monkeypatch, capsys
):
    path, run = user_manifest
    manifest = Manifest.load(path)
    assert manifest.digest("demo") not in (None, manifest.entries["demo"].digest)  # the run is there, and differs
    assert check(manifest, recollect=False) == []
    # the CLI's --check re-collects episodes of every committed study (minutes: the committed-manifest test
    # re-collects one); what a user's run does to the verdict does not depend on that
    monkeypatch.setattr("fabrivla_rl.reproduce.recollect.recollect_problems", lambda *a, **k: [])
    assert main(["reproduce", "--manifest", str(path), "--check"]) == 0
    assert "not compared" in capsys.readouterr().out


def test_the_explicit_check_of_a_users_run_names_the_difference_in_one_line(user_manifest, tmp_path, capsys):
    path, run = user_manifest
    assert main(["reproduce", "--manifest", str(path), "demo", "--check-run", str(run)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "differs from the committed artifacts/demo beyond 1e-05" in err[0]
    assert "differs: report.json" in err[0] and "tables/" not in err[0]  # only the changed file

    # a committed entry's own output compares with what is committed of it
    assert main(["reproduce", "--manifest", str(path), "demo_report", "--check-run", str(run / "report")]) == 2
    assert "differs from the committed artifacts/demo beyond 1e-05: differs: report.json" in capsys.readouterr().err

    same = _user_demo(tmp_path / "same", change_one_byte=False)  # the committed report, on another machine
    report = same / "report" / "report.json"
    record = json.loads(report.read_text())
    record["machine"], record["request"]["out"] = "another machine (1 threads)", str(same)  # not results
    report.write_text(json.dumps(record))
    assert main(["reproduce", "--manifest", str(path), "demo", "--check-run", str(same)]) == 0
    assert "matches the committed artifacts/demo within 1e-05" in capsys.readouterr().out


def test_the_explicit_check_refuses_what_it_cannot_compare_in_one_line(user_manifest, tmp_path, capsys):
    path, _ = user_manifest
    assert main(["reproduce", "--manifest", str(path), "demo", "--check-run", str(tmp_path / "none")]) == 2
    assert "does not exist; run `fabrivla-rl demo --out" in capsys.readouterr().err
    assert main(["reproduce", "--manifest", str(path), "--check-run", str(tmp_path)]) == 2
    assert "name that entry" in capsys.readouterr().err
    unfinished = tmp_path / "unfinished"
    (unfinished / "report").mkdir(parents=True)
    assert main(["reproduce", "--manifest", str(path), "demo", "--check-run", str(unfinished)]) == 2
    assert "holds no finished demo report" in capsys.readouterr().err
