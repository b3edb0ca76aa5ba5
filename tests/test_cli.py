import subprocess
import sys

import pytest

from fabrivla_rl.cli import main


def _run(*args):
    return subprocess.run([sys.executable, "-m", "fabrivla_rl.cli", *args], capture_output=True, text=True)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--tasks", "reach-v2", "--out", "x"], "unknown Meta-World MT50 task 'reach-v2'"),
        (["--tasks", "reach-v3", "--split", "validation", "--out", "x"], "unknown split"),
        (["--tasks", "reach-v3", "--episodes", "0", "--out", "x"], "--episodes must be >= 1"),
    ],
)
def test_bad_input_is_one_line_and_nonzero(args, message, tmp_path):
    result = _run("collect-demos", *[str(tmp_path / a) if a == "x" else a for a in args])
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in result.stderr


def test_collect_demos_cli_writes_the_summary(tmp_path, capsys):
    code = main(
        [
            "collect-demos",
            "--tasks",
            "reach-v3",
            "--episodes",
            "1",
            "--workers",
            "0",
            "--image-size",
            "32",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "| reach-v3 | easy | 1 | 1 | 0 | 0 | 1.00 |" in out
    assert (tmp_path / "summary.md").exists()


def test_tasks_lists_all_tiers(capsys):
    assert main(["tasks"]) == 0
    out = capsys.readouterr().out
    assert "easy (28)" in out and "very_hard (5)" in out and "pick-place-wall-v3" in out


@pytest.mark.parametrize(
    "args, message",
    [
        (["--tasks", "reach-v2"], "unknown Meta-World MT50 task 'reach-v2'"),
        (["--tasks", "reach-v3", "--conditions", "nominal,fog"], "unknown condition 'fog'"),
        (["--tasks", "reach-v3", "--workers", "0"], "workers must be >= 1"),
        (
            ["--tasks", "reach-v3", "--policy", "no/such/checkpoint"],
            "a FabriVLA checkpoint directory (or artifact:NAME) or a 'package.module:factory'; no/such/checkpoint is none",
        ),
        (["--tasks", "reach-v3", "--jcac", "no/such/calibration.json"], "cannot read calibration artifact"),
        (["--plan", "no/such/plan.json"], "cannot read run plan"),
        (["--tasks", "reach-v3", "--replan-threshold", "0.5"], "--replan-threshold needs JCAC's radius"),
        (["--tasks", "reach-v3", "--references", "1.5"], "reference_fraction must be in [0, 1]"),
    ],
)
def test_collect_bad_input_is_one_line_and_nonzero(args, message, tmp_path):
    result = _run("collect", *args, "--out", str(tmp_path / "run"))
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in result.stderr


def test_collect_cli_writes_buffers_and_resumes(tmp_path, capsys):
    args = [
        "collect",
        "--tasks",
        "reach-v3",
        "--episodes",
        "1",
        "--workers",
        "1",
        "--image-size",
        "32",
        "--out",
        str(tmp_path / "run"),
        "--no-progress",
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "estimated at most" in out.splitlines()[0] and "ran 1 episodes" in out
    summary = tmp_path / "results" / "brightness" / "summary.md"  # a results folder without the buffers
    assert main([*args, "--summary-to", str(summary)]) == 0
    assert "1 of 1 episodes were already on disk" in capsys.readouterr().out
    assert main([*args, "--n-exec", "3"]) == 2  # other settings than the run on disk
    assert (tmp_path / "run" / "summary.md").read_text().count("| reach-v3 | 1/1 |") == 1  # success per condition
    assert summary.read_text() == (tmp_path / "run" / "summary.md").read_text()


@pytest.mark.parametrize(
    "args, message",
    [
        (["study", "stress"], "give the study plan"),
        (["study", "stress", "--plan", "no/such/plan.json"], "cannot read the study plan"),
        (
            ["jcac-study", "--policy", "p", "--out", "no/such/dir", "--decisions", "d"],
            "run 'fabrivla-rl jcac-design' first",
        ),
        (
            ["collect", "--tasks", "reach-v3", "--conditions", "displace@30:0.05", "--out", "o"],
            "displace@<int:float:float> needs 3 argument(s)",
        ),
    ],
)
def test_study_bad_input_is_one_line_and_nonzero(args, message):
    result = _run(*args)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in result.stderr
