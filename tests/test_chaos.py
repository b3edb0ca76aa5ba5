"""The chaos harness (``benchmarks/chaos.py``): its comparison can fail, its fault sites are checked,
and a sampled case — seeded by the commit, so CI covers other kill points on
every commit — passes: killed by SIGKILL at a named site, nothing partial readable, resumed,
equal to the uninterrupted run."""

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.faults import SITES, parse

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("chaos", ROOT / "benchmarks" / "chaos.py")
chaos = importlib.util.module_from_spec(_spec)
sys.modules["chaos"] = chaos  # its dataclasses look their module up
_spec.loader.exec_module(chaos)


def test_fault_specs_are_checked_and_every_scenario_names_known_sites():
    assert parse("commit-renamed@3") == ("commit-renamed", 3) and parse("worker-episode") == ("worker-episode", 1)
    for bad, message in (
        ("no-such-site@1", "unknown fault site"),
        ("commit-done@0", ">= 1"),
        ("commit-done@x", ">= 1"),
    ):
        with pytest.raises(ConfigurationError, match=message):
            parse(bad)
    assert {site for s in chaos.SCENARIOS for site in s.sites} == set(SITES)  # every site is exercised


def test_the_comparison_ignores_time_and_catches_everything_else(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for root, seconds, pid in ((a, 1.5, 11), (b, 9.25, 22)):
        (root / "episodes" / "000000" / "decisions").mkdir(parents=True)
        (root / "run.json").write_text(
            json.dumps({"seconds": seconds, "tasks": ["x"], "rate": {"decisions_per_s": pid}})
        )
        (root / ".writer.lock").write_text(json.dumps({"pid": pid}))
        (root / "episodes" / "000000" / "decisions" / "latency_s.memmap").write_bytes(os.urandom(8))
        (root / "episodes" / "000000" / "decisions" / "action.memmap").write_bytes(b"\x00\x01")
        (root / "logs" / "scalars").mkdir(parents=True)
    (a / "logs" / "scalars" / "loss.csv").write_text("1,0.5\n2,0.4\n")
    (b / "logs" / "scalars" / "loss.csv").write_text("1,0.5\n2,0.9\n2,0.4\n")  # a resume repeated step 2
    assert chaos.differences(a, b) == []
    (b / "episodes" / "000000" / "decisions" / "action.memmap").write_bytes(b"\x00\x02")
    (b / "run.json").write_text(json.dumps({"seconds": 1, "tasks": ["y"], "rate": {}}))
    (a / "extra.json").write_text("{}")
    assert chaos.differences(a, b) == [
        "only in the uninterrupted run: extra.json",
        "differs: episodes/000000/decisions/action.memmap",
        "differs: run.json",
    ]


def test_reports_compare_without_their_timing_columns_and_nan_equals_nan(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    table = "| rule | success | policy s / episode |\n|---|---|---|\n| fixed | {} | {} |\n"
    for root, success, seconds in ((a, "0.50", "0.21"), (b, "0.50", "0.33")):
        root.mkdir()
        (root / "report.md").write_text(table.format(success, seconds))
        (root / "report.json").write_text(json.dumps({"coverage": float("nan"), "policy_s_per_episode": seconds}))
    assert chaos.differences(a, b) == []  # a time column and a NaN cell are not differences
    (b / "report.md").write_text(table.format("0.75", "0.33"))
    (b / "report.json").write_text(json.dumps({"coverage": 0.5}))
    assert chaos.differences(a, b) == ["differs: report.json", "differs: report.md"]


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    except OSError:
        return "0"


@pytest.mark.slow
def test_a_sampled_subset_of_kill_points_resumes_to_the_uninterrupted_result(tmp_path):
    seed = os.environ.get("FABRIVLA_CHAOS_SEED", _commit())
    cases = chaos.sample_cases(1, seed, quick_only=True)
    rows = chaos.run(cases, tmp_path, progress=lambda *a: None)
    assert len(rows) == 1
    for row in rows:
        assert row["killed"], row  # the kill landed before the command finished
        assert not row["partial"], row  # nothing a reader could misread
        assert row["resumed_rc"] == 0 and row["differences"] == [], row
