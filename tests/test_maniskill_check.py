"""The ManiSkill3 GPU check script runs its whole logic on the CPU, against the stand-in of ManiSkill's API."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_maniskill_check_measures_every_batch_size_and_collects(tmp_path):
    out = tmp_path / "check.json"
    cmd = [
        sys.executable,
        str(ROOT / "benchmarks" / "maniskill_check.py"),
        "--suite",
        "tests.synthetic_maniskill:SUITE",
        "--batch-sizes",
        "1,3",
        "--steps",
        "10",
        "--episodes",
        "4",
        "--image-size",
        "16",
        "--out",
        str(out),
    ]
    result = subprocess.run(
        cmd, env=os.environ | {"PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(out.read_text())
    assert [r["num_envs"] for r in report["rows"]] == [1, 3] and "CPU" in report["device"]
    for row in report["rows"]:
        assert row["raw_steps_s"] > 0 and row["suite_steps_s"] > 0 and row["render_ms"] > 0
        assert row["suite_over_raw"] == row["suite_steps_s"] / row["raw_steps_s"]
    assert (
        report["rows"][0]["layout_per_slot_reproducible"] is None and report["rows"][1]["layout_per_slot_reproducible"]
    )
    assert report["collect"]["ran"] == 4 and report["collect"]["slots"] == 3
    assert "| 3 |" in result.stdout and "vectorized collection, 3 slots: 4 episodes" in result.stdout
