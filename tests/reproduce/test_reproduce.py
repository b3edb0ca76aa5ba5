"""``fabrivla-rl reproduce`` on a tiny manifest (toy demonstrations -> a tiny FabriVLA): the plan, a
regeneration from nothing that matches its recorded digest, and checks that catch a hand edit
and a changed input."""

import json
import os
from pathlib import Path

import pytest

from fabrivla_rl.cli import main
from fabrivla_rl.reproduce import Manifest, adopt, check, reproduce

ROOT = Path(__file__).resolve().parents[2]
TOY = ["--suite", "tests.toy_suite:SUITE", "--tasks", "reach-left,reach-right"]
ENTRIES = {
    "demos": {
        "kind": "demonstrations",
        "command": ["collect-demos", *TOY, "--episodes", "2", "--image-size", "28", "--out", "{out}", "--no-progress"],
        "out": "runs/demos",
    },
    "policy": {
        "kind": "policy",
        "command": ["train", "--data", "{demos}", "--config", "tiny", "--steps", "2", "--batch-size", "4"]
        + ["--out", "{out}", "--no-progress"],
        "out": "artifacts/policy",
        "inputs": {"demos": None},
        "resume": "--resume",
    },
}


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """The tiny manifest, produced once from nothing with ``--update``."""
    root = tmp_path_factory.mktemp("reproduce")
    path = root / "manifest.json"
    path.write_text(json.dumps({"version": 1, "root": ".", "entries": ENTRIES}))
    env = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env]))  # the toy suite, in the subprocesses
    try:
        assert main(["reproduce", "--manifest", str(path), "--update"]) == 0
    finally:
        os.environ.pop("PYTHONPATH") if env is None else os.environ.__setitem__("PYTHONPATH", env)
    return root, path


def test_the_dry_run_prints_every_step_in_dependency_order_with_its_time(made, capsys):
    _, path = made
    assert main(["reproduce", "--manifest", str(path), "--dry-run", "policy"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("[1/2] keep demos (demonstrations, current): fabrivla-rl collect-demos")
    assert lines[1].startswith("[2/2] keep policy (policy, current): fabrivla-rl train --data ")
    assert all("expected " in line and " s" in line for line in lines[:2])  # recorded times
    assert lines[2].startswith("0 of 2 steps to run")


def test_a_step_without_a_time_is_expected_to_take_what_the_same_command_took(made, tmp_path, capsys):
    _, path = made
    raw = json.loads(path.read_text())
    raw["entries"]["demos_again"] = {**raw["entries"]["demos"], "out": "runs/demos_again", "seconds": None}
    raw["entries"]["demos_again"].pop("digest")
    raw["root"] = str(path.parent)
    (tmp_path / "manifest.json").write_text(json.dumps(raw))
    manifest = Manifest.load(tmp_path / "manifest.json")
    assert manifest.expected("demos_again") == (manifest.entries["demos"].seconds, "demos")
    assert manifest.expected("policy") == (manifest.entries["policy"].seconds, None)
    assert main(["reproduce", "--manifest", str(tmp_path / "manifest.json"), "--dry-run", "demos_again"]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert "run demos_again" in line and "(as demos, the same command)" in line and "time unknown" not in line


def test_a_regenerated_entry_matches_its_recorded_digest_and_the_chain_holds(made, monkeypatch, capsys):
    root, path = made
    manifest = Manifest.load(path)
    recorded = manifest.entries["policy"].digest
    assert recorded and manifest.entries["policy"].inputs == {"demos": manifest.entries["demos"].digest}
    made_with = manifest.entries["policy"].environment  # what decides a result, where it was made
    assert {"torch", "numpy", "mujoco"} <= set(made_with["packages"]) and made_with["cpu"] and "python" in made_with
    import shutil

    shutil.rmtree(root / "artifacts" / "policy")  # what a fresh clone lacks
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    assert main(["reproduce", "--manifest", str(path), "policy"]) == 0  # no --update: checked against the record
    assert Manifest.load(path).digest("policy") == recorded
    assert check(Manifest.load(path)) == []
    assert main(["reproduce", "--manifest", str(path), "--check"]) == 0


def test_check_names_the_entry_whose_output_was_edited_and_the_one_whose_input_changed(made, tmp_path, capsys):
    root, path = made
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    # another checkout: the outputs name the paths they were made in, and still digest as recorded
    assert "reproduce" in (copy / "artifacts" / "policy" / "train.json").read_text()
    assert check(Manifest.load(copy / "manifest.json")) == []
    report = copy / "artifacts" / "policy" / "train.json"
    record = json.loads(report.read_text())
    record["final_loss_mean_last_50"] *= 0.5  # a report edited by hand
    report.write_text(json.dumps(record))
    assert main(["reproduce", "--manifest", str(copy / "manifest.json"), "--check"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fabrivla-rl reproduce: error: policy: artifacts/policy is not what")
    # the recorded demonstrations change (a new dataset): the policy made from the old one is named
    shutil.copytree(root / "artifacts", copy / "artifacts", dirs_exist_ok=True)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["entries"]["demos"]["digest"] = "0" * 16
    (copy / "manifest.json").write_text(json.dumps(manifest))
    problems = check(Manifest.load(copy / "manifest.json"))
    assert not any(p.startswith("demos:") for p in problems)  # runs/ holds a user's own outputs: not compared
    assert any(p.startswith("policy: made from demos at digest") for p in problems)
    # ... unless asked for: then the demonstrations there are named as not what the manifest records
    assert (
        main(
            [
                "reproduce",
                "--manifest",
                str(copy / "manifest.json"),
                "demos",
                "--check-run",
                str(copy / "runs" / "demos"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        len(err) == 1
        and "demos: " in err[0]
        and "is not what the manifest recorded (digest 0000000000000000 -> " in err[0]
    )


def test_adopt_pins_committed_inputs_and_leaves_an_open_input_under_runs_open(made, tmp_path):
    root, path = made
    raw = json.loads(path.read_text())
    raw["root"] = str(root)
    raw["entries"]["policy_copy"] = {**raw["entries"]["policy"], "inputs": {"demos": None, "policy": None}}
    raw["entries"]["policy_copy"].pop("digest")
    (tmp_path / "manifest.json").write_text(json.dumps(raw))
    manifest = Manifest.load(tmp_path / "manifest.json")
    assert adopt(manifest, ["policy_copy"], say=lambda _: None) == 3  # its inputs too: demos, policy
    inputs = Manifest.load(tmp_path / "manifest.json").entries["policy_copy"].inputs
    assert inputs == {"demos": None, "policy": manifest.entries["policy"].digest}


def test_a_manifest_with_a_cycle_or_an_unknown_input_is_refused_in_one_line(tmp_path, capsys):
    entries = {"a": {"command": ["x"], "out": "a", "inputs": {"b": None}}, "b": {"command": ["x"], "out": "b"}}
    for bad, message in (
        ({**entries, "b": {"command": ["x"], "out": "b", "inputs": {"a": None}}}, "cycle: a -> b -> a"),
        ({"a": entries["a"]}, "entry a reads b, which the manifest lacks"),
    ):
        path = tmp_path / "manifest.json"
        path.write_text(json.dumps({"version": 1, "entries": bad}))
        assert main(["reproduce", "--manifest", str(path), "--dry-run"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err


def test_an_entry_declared_in_the_file_while_a_step_runs_survives_the_step_s_record(tmp_path):
    path = tmp_path / "manifest.json"
    step = {"kind": "result", "command": ["demo", "--out", "{out}"], "out": "artifacts/made"}
    path.write_text(json.dumps({"version": 1, "root": ".", "entries": {"made": step}}))

    def runner(argv):  # the step writes its output; meanwhile a user declares another entry in the file
        Path(argv[-1]).mkdir(parents=True, exist_ok=True)
        (Path(argv[-1]) / "report.json").write_text('{"x": 1}')
        raw = json.loads(path.read_text())
        raw["entries"]["declared"] = {**step, "out": "artifacts/declared"}
        path.write_text(json.dumps(raw))

    reproduce(Manifest.load(path), ["made"], update=True, say=lambda line: None, runner=runner)
    saved = json.loads(path.read_text())["entries"]
    assert saved["declared"]["out"] == "artifacts/declared" and "digest" not in saved["declared"]
    assert saved["made"]["digest"] == Manifest.load(path).digest("made") is not None
