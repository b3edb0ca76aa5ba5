"""The committed results manifest: every committed output and digest chain as recorded (what CI checks),
and a plan a fresh clone can print."""

import subprocess
import zlib
from pathlib import Path

from fabrivla_rl.cli import main
from fabrivla_rl.reproduce import Manifest, check, status
from fabrivla_rl.reproduce.manifest import not_ignored
from fabrivla_rl.reproduce.run import INTERRUPTED, UNRECORDED

ROOT = Path(__file__).resolve().parents[2]
MANIFEST = ROOT / "artifacts" / "manifest.json"


def _sampled_study(manifest: Manifest) -> set[str]:
    """One committed study with tables, drawn by the commit (CI covers them all over commits; the CLI's
    ``--check`` re-collects every one)."""
    from fabrivla_rl.reproduce.recollect import recollectable

    with_tables = [e.name for e in manifest.entries.values() if (manifest.path(e.name) / "tables").is_dir()]
    studies = sorted(name for name in with_tables if recollectable(manifest.path(name))[0])
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout
    return {studies[zlib.crc32(head.encode()) % len(studies)]} if studies else set()


def test_every_committed_output_and_input_digest_is_as_recorded(monkeypatch):
    manifest = Manifest.load(MANIFEST)
    monkeypatch.chdir(ROOT)  # the runs' policy labels name repository paths
    recollected = _sampled_study(manifest)
    assert check(manifest, recollect=recollected) == []
    committed = [e for e in manifest.entries.values() if not e.out.startswith("runs/")]
    # nothing committed goes unchecked but a study declared and not run yet (its folder: its plan, its lock)
    assert committed and all(e.digest or status(manifest, e) in (UNRECORDED, INTERRUPTED) for e in committed)
    for entry in (e for e in committed if not e.digest):
        kept = {p.name for p in not_ignored(ROOT, manifest.path(entry.name)) or ()}  # what a clone has of it
        assert kept <= {"plan.json", "lock.json"}, entry.name
    assert all(manifest.path(e.name).exists() for e in committed)


def test_the_dry_run_prints_every_step_with_its_expected_time(capsys, monkeypatch):
    monkeypatch.chdir(ROOT)  # the commands name repository paths (plans under artifacts/)
    assert main(["reproduce", "--manifest", str(MANIFEST), "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    entries = Manifest.load(MANIFEST).entries
    assert len(lines) == len(entries) + 1 and lines[-1].split()[1:3] == ["of", str(len(entries))]
    assert all(" -- expected " in line for line in lines[:-1])
    studies = [line for line in lines if "(study, " in line]
    assert studies and all("fabrivla-rl study " in line for line in studies)
