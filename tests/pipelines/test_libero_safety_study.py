"""The LIBERO-Safety-style study pipeline on the toy suite: declared, dev run, frozen window,
confirmation run with repeated rollouts, report; the frozen window is never re-chosen."""

import json
import shutil

import pytest

from fabrivla_rl.cli import main
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.studies.jcac.calibrate import calibrate_policy
from fabrivla_rl.studies.libero_safety.plan import LiberoSafetyPlan
from tests import study_tables
from tests.golden.reports import check_report, reseed

QUIET = {"progress": False, "say": lambda *a, **k: None}


@pytest.fixture(scope="module")
def study(toy_checkpoints, toy_demos, tmp_path_factory):
    root = tmp_path_factory.mktemp("libero_safety")
    reseed()  # the golden report's inputs, whatever ran before
    policy = root / "policy"
    shutil.copytree(toy_checkpoints[0], policy)
    calibrate_policy(str(policy), toy_demos, root / "jcac", epochs=3, **QUIET)
    plan = {
        "study": "libero-safety",
        "out": str(root / "study"),
        "policy": str(policy),
        "jcac": str(root / "jcac" / "calibration_transformer.json"),
        "tasks": "all",
        "episodes": 3,
        "rollouts": 2,
        "dev_episodes": 2,
        "dev_rollouts": 2,
        "windows": [5, 10],
        "image_size": 28,
        "workers": 1,
        "n_boot": 200,
    }
    path = root / "plan.json"
    path.write_text(json.dumps(plan))
    assert main(["study", "declare", str(path)]) == 0
    assert main(["study", "libero-safety", "--plan", str(path), "--no-progress"]) == 0
    return root, path, json.loads((root / "study" / "libero_safety_report.json").read_text())


def test_the_report_counts_configurations_rollouts_and_ranks_failures(study):
    root, _, report = study
    assert report["episodes"] == 2 * 3 * 2 and report["configurations"] == 2 * 3
    assert 0 <= report["prevalence"] <= 1 and report["selective_risk"]["prevalence"] == report["prevalence"]
    assert report["selective_risk"]["risk"][-1] == pytest.approx(report["prevalence"])
    assert set(report["event_windows"]) == {"5", "10"}
    assert (root / "study" / "libero_safety_report.png").stat().st_size > 0
    assert "paper (§5.3)" in (root / "study" / "libero_safety_report.md").read_text()


def test_the_window_is_frozen_on_the_dev_run_before_the_confirmation_run(study):
    root, path, report = study
    window = json.loads((root / "study" / "window.json").read_text())
    assert window["window"] in (5, 10) and "no valid event" in window["why"]  # the toy suite has no monitor
    dev = json.loads((root / "study" / "dev" / "plan.json").read_text())["items"]
    run = json.loads((root / "study" / "run" / "plan.json").read_text())["items"]
    assert {i["split"] for i in dev} == {"dev"} and {i["split"] for i in run} == {"test"}
    assert not {(i["task"], i["seed"]) for i in dev} & {(i["task"], i["seed"]) for i in run}
    window["window"] = 10 if window["window"] == 5 else 5
    (root / "study" / "window.json").write_text(json.dumps(window))  # a re-run reads, never re-chooses
    assert main(["study", "libero-safety", "--plan", str(path), "--no-progress"]) == 0
    again = json.loads((root / "study" / "libero_safety_report.json").read_text())
    assert again["event_window"]["window"] == window["window"]


def test_plans_are_checked():
    with pytest.raises(ConfigurationError, match="disjoint"):
        LiberoSafetyPlan("o", "p", "j", split="dev")
    with pytest.raises(ConfigurationError, match="positive"):
        LiberoSafetyPlan("o", "p", "j", windows=(0,))


def test_the_report_is_the_golden_one(study):
    root = study[0]
    out = root / "study"
    check_report(
        "libero_safety",
        out / "libero_safety_report.json",
        root,
        [root / "policy", root / "jcac"],
        out / "lock.json",
        choices=("event_window.window",),
    )


def test_the_headline_figures_recompute_from_the_compact_tables_with_pandas_alone(study):
    study_tables.assert_headlines_recompute(study[0] / "study", "libero-safety")


def test_two_of_its_episodes_recollect_as_its_tables_hold_them(study):
    study_tables.assert_two_episodes_recollect(study[0] / "study")
