"""A policy named as ``package.module:factory`` collects, calibrates and runs a declared study through the
CLI with no library change (the policy registry's open end)."""

import json

from fabrivla_rl.cli import main
from fabrivla_rl.collectors import RunBuffer
from fabrivla_rl.policies.jcac import Calibration
from fabrivla_rl.policies.loading import load_collection_policy

FACTORY = "tests.pipelines.factory_policy:tinyvla"


def test_a_factory_policy_collects_calibrates_and_runs_a_study(toy_demos, tmp_path, capsys):
    common = ["--suite", "tests.toy_suite:SUITE", "--image-size", "28", "--workers", "1", "--no-progress"]
    assert (
        main(
            [
                "collect",
                "--policy",
                FACTORY,
                "--tasks",
                "all",
                "--episodes",
                "1",
                "--out",
                str(tmp_path / "run"),
                *common,
            ]
        )
        == 0
    )
    assert len(RunBuffer(tmp_path / "run").episodes()["success"]) == 2
    splits = [f"--{s.replace('_', '-')}={toy_demos[s]}" for s in ("scale_fit", "dev", "calibration", "test")]
    assert (
        main(
            [
                "calibrate",
                "--policy",
                FACTORY,
                *splits,
                "--out",
                str(tmp_path / "jcac"),
                "--epochs",
                "2",
                "--no-progress",
            ]
        )
        == 0
    )
    artifact = tmp_path / "jcac" / "calibration_transformer.json"
    assert Calibration.load(artifact).policy_fingerprint == load_collection_policy(FACTORY).fingerprint
    plan = {
        "out": str(tmp_path / "study"),
        "policy": FACTORY,
        "jcac": str(artifact),
        "tasks": "all",
        "episodes": 2,
        "conditions": ["nominal", "brightness@0.6"],
        "image_size": 28,
        "coverage_episodes": 0,
        "n_boot": 100,
        "workers": 1,
    }
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    assert main(["study", "stress", "--plan", str(tmp_path / "plan.json"), "--no-progress"]) == 0
    report = json.loads((tmp_path / "study" / "stress_report.json").read_text())
    assert report["conditions"]["nominal"]["episodes"] == report["conditions"]["brightness@0.6"]["episodes"] == 4
    lock = json.loads((tmp_path / "study" / "lock.json").read_text())
    assert lock["fingerprints"]["policy"].startswith("tinyvla:") and lock["plan"]["policy"] == FACTORY


def test_a_factory_that_refuses_an_option_says_so_in_one_line(tmp_path, capsys):
    argv = ["collect", "--policy", FACTORY, "--noise-std", "0.1", "--tasks", "all", "--out", str(tmp_path / "r")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "takes no noise" in err and len(err.strip().splitlines()) == 1
