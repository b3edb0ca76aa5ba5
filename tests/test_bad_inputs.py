"""Bad input is refused up front: one line, exit 2, nothing created, an existing run directory untouched.

The table (categories: numbers, paths, names, sizes, plan fields) is listed in docs/reliability.md.
Each case runs in-process through ``fabrivla_rl.cli.main``.
"""

import hashlib
import json
from pathlib import Path

import pytest

from fabrivla_rl.cli import main

C = ["collect", "--tasks", "reach-v3", "--episodes", "1", "--image-size", "32", "--max-steps", "20"]
D = ["collect-demos", "--tasks", "reach-v3", "--episodes", "1", "--image-size", "32"]
T = ["train", "--data", "DEMOS"]

#: (category, argv with OUT for the output directory, what the one line must say)
CASES = [
    ("numbers", [*C, "--episodes", "0"], "episodes per task must be >= 1"),
    ("numbers", [*C, "--workers", "0"], "workers must be >= 1"),
    ("numbers", [*C, "--max-steps", "0"], "must be >= 1"),
    ("numbers", [*C, "--max-steps", "100000"], "max_episode_steps must be in 1..500"),
    ("numbers", [*C, "--references", "1.5"], "must be in [0, 1]"),
    ("numbers", [*C, "--references", "nan"], "must be in [0, 1]"),
    ("numbers", [*C, "--latency-steps", "-1"], "latency budget"),
    ("numbers", [*C, "--conditions", "displace@15:nan:0"], "needs finite numbers"),
    ("numbers", [*C, "--conditions", "state-noise@inf"], "needs finite numbers"),
    ("numbers", [*C, "--conditions", "brightness@x"], "needs 1 argument(s)"),
    ("numbers", [*D, "--episodes", "0"], "--episodes must be >= 1"),
    ("numbers", [*D, "--image-stride", "0"], "--image-stride must be >= 1"),
    ("numbers", [*T, "--steps", "0"], "steps and batch size must be >= 1"),
    ("numbers", [*T, "--batch-size", "0"], "steps and batch size must be >= 1"),
    ("numbers", [*T, "--lr", "nan"], "learning rate must be a positive number"),
    ("numbers", [*T, "--lr", "-1"], "learning rate must be a positive number"),
    ("numbers", ["demo", "--episodes", "0"], "--episodes must be >= 1"),
    ("numbers", ["demo", "--videos", "-1"], "--videos must be >= 0"),
    ("numbers", ["demo", "--dev", "3"], "dev"),
    ("numbers", ["serve", "--policy", "random", "--port", "70000"], "--port must be in 0..65535"),
    ("numbers", [*C, "--episodes", "two"], "invalid int value"),
    ("sizes", [*C, "--image-size", "0"], "image size must be at least 8x8"),
    ("sizes", [*C, "--image-size", "4"], "image size must be at least 8x8"),
    ("sizes", [*D, "--image-size", "0"], "--image-size must be at least 8"),
    ("paths", [*C, "--out", "/dev/null/x"], "cannot be created: /dev/null is not a directory"),
    ("paths", [*C, "--out", "AFILE"], "is a file, not a directory"),
    ("paths", [*C, "--summary-to", "/dev/null/x/summary.md"], "--summary-to /dev/null/x cannot be created"),
    ("paths", [*C, "--summary-to", "."], "is a directory; name the Markdown file"),
    ("paths", [*D, "--out", "/dev/null/x"], "cannot be created"),
    ("paths", ["train", "--data", "missing", "--out", "OUT"], "is not a demonstration dataset"),
    ("paths", [*T, "--heldout", "missing"], "is not a demonstration dataset"),
    ("paths", [*T, "--out", "/dev/null/x"], "cannot be created"),
    ("paths", ["demo", "--out", "/dev/null/x"], "cannot be created"),
    ("paths", [*C, "--policy", "no/such/dir"], "--policy must be one of"),
    ("paths", [*C, "--policy", "expert", "--jcac", "missing.json"], "cannot read calibration artifact"),
    ("paths", ["study", "stress", "--plan", "missing.json"], "cannot read the study plan"),
    ("paths", ["export-policy", "missing", "OUT"], "is not a FabriVLA checkpoint"),
    ("paths", ["export-lerobot", "missing", "OUT"], "does not exist"),
    ("paths", ["import-lerobot", "missing", "OUT", "--suite", "mt50"], "does not exist or is not a directory"),
    ("names", [*C, "--tasks", "nope-v3"], "unknown Meta-World MT50 task 'nope-v3'"),
    ("names", [*C, "--suite", "nosuite"], "unknown suite 'nosuite'"),
    ("names", [*C, "--conditions", "sunshine@2"], "unknown condition 'sunshine'"),
    ("names", [*C, "--cameras", "nocam"], "unknown camera(s) ['nocam']"),
    ("names", [*C, "--render-preset", "bogus"], "invalid choice: 'bogus'"),
    ("names", [*C, "--layout", "bogus"], "invalid choice: 'bogus'"),
    ("names", [*D, "--tasks", "nope"], "unknown Meta-World MT50 task 'nope'"),
    ("names", [*T, "--policy-class", "bogus"], "invalid choice: 'bogus'"),
    ("names", [*T, "--policy-class", "tinyvla", "--euler-steps", "3"], "FabriVLA only"),
    ("names", ["demo", "--perturbation", "sunshine@2"], "unknown condition 'sunshine'"),
    ("names", ["eval", "--policy", "expert", "--tasks", "nope"], "unknown Meta-World MT50 task"),
    ("names", ["jcac-design", "--policy", "expert", "--decisions", "DECISIONS"], "needs a learned policy"),
    ("names", ["serve", "--policy", "no/such"], "--policy must be one of"),
    ("names", ["no-such-command"], "invalid choice: 'no-such-command'"),
]
PLAN_FIELDS = [
    ({"episodes": 0}, "episodes"),
    ({"windows": [-1]}, "event windows are positive"),
    ({"split": "dev"}, "disjoint splits"),
    ({"rollouts": 0}, "rollouts"),
    ({"no_such_field": 1}, "no_such_field"),
    ({"study": "no-such-study"}, "no-such-study"),
]


def _snapshot(root: Path) -> dict:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def existing_run(tmp_path_factory):
    """A real run directory (one MT50 episode) and a demonstration dataset, to be refused into."""
    root = tmp_path_factory.mktemp("existing")
    assert main([*C, "--workers", "1", "--no-progress", "--out", str(root / "run")]) == 0
    assert main([*D, "--workers", "0", "--no-progress", "--out", str(root / "demos")]) == 0
    return root


def _argv(argv, out: Path, root: Path) -> list[str]:
    names = {"OUT": str(out), "AFILE": str(root / "afile"), "DEMOS": str(root / "demos"), "DECISIONS": str(out / "d")}
    argv = [names.get(a, a) for a in argv]
    if "--out" not in argv and argv[0] not in (
        "serve",
        "study",
        "export-policy",
        "export-lerobot",
        "import-lerobot",
        "no-such-command",
    ):
        argv += ["--out", str(out)]
    return argv


def _refused(argv, capsys, message) -> None:
    capsys.readouterr()
    try:
        rc = main(argv + ["--no-progress"] if argv[0] in ("collect", "collect-demos", "train", "demo") else argv)
    except SystemExit as stop:  # argparse: an unknown command or a bad option value
        rc = stop.code
    err = [line for line in capsys.readouterr().err.strip().splitlines() if line.strip()]
    assert rc == 2 and len(err) == 1, err
    assert message is None or message in err[0], err[0]


@pytest.mark.parametrize(
    ("category", "argv", "message"), CASES, ids=[f"{c}:{' '.join(a[1:])[:60]}" for c, a, _ in CASES]
)
def test_a_bad_input_is_refused_in_one_line_with_nothing_written(
    category, argv, message, tmp_path, capsys, existing_run
):
    (tmp_path / "afile").write_text("x")
    out = tmp_path / "out"
    roots = {**{n: existing_run / n for n in ("demos",)}}
    argv = _argv(argv, out, tmp_path)
    argv = [str(roots["demos"]) if a == str(tmp_path / "demos") else a for a in argv]
    _refused(argv, capsys, message)
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


@pytest.mark.parametrize("argv", [a for c, a, _ in CASES if a[0] == "collect"][:8], ids=lambda a: " ".join(a[8:]))
def test_a_refused_collect_leaves_an_existing_run_directory_byte_identical(argv, existing_run, capsys):
    run = existing_run / "run"
    before = _snapshot(run)
    _refused([*argv, "--out", str(run)], capsys, None)  # its own error, or "holds a run with other settings"
    assert _snapshot(run) == before


@pytest.mark.parametrize(("change", "message"), PLAN_FIELDS, ids=[next(iter(c)) for c, _ in PLAN_FIELDS])
def test_a_bad_plan_field_is_refused_in_one_line_with_nothing_written(change, message, tmp_path, capsys):
    plan = json.loads(Path("artifacts/libero_safety_rebuilt/plan.json").read_text()) | {"out": str(tmp_path / "study")}
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(plan | change))
    _refused(["study", "libero-safety", "--plan", str(path)], capsys, message)
    assert not (tmp_path / "study").exists()


def test_the_table_covers_at_least_forty_inputs_in_every_category():
    categories = {c for c, _, _ in CASES}
    assert len(CASES) + len(PLAN_FIELDS) >= 40 and categories == {"numbers", "sizes", "paths", "names"}
