"""The closed-loop coverage study on the toy suite: declared, run, reported; its checks refuse bad inputs."""

import json
import shutil

import numpy as np
import pytest

from fabrivla_rl.cli import main
from fabrivla_rl.data import RunBuffer
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.studies.closed_loop.plan import ClosedLoopPlan
from fabrivla_rl.studies.jcac.calibrate import calibrate_policy
from tests import study_tables
from tests.golden.reports import check_report, reseed

QUIET = {"progress": False, "say": lambda *a, **k: None}
CONDITIONS = ["nominal", "delay@1", "brightness@0.6"]


@pytest.fixture(scope="module")
def study(toy_checkpoints, toy_demos, tmp_path_factory):
    root = tmp_path_factory.mktemp("closed_loop")
    reseed()  # the golden report's inputs, whatever ran before
    policy = root / "policy"
    shutil.copytree(toy_checkpoints[0], policy)
    calibrate_policy(str(policy), toy_demos, root / "jcac", epochs=3, **QUIET)
    plan = {
        "study": "closed-loop-coverage",
        "out": str(root / "study"),
        "policy": str(policy),
        "jcac": str(root / "jcac" / "calibration_transformer.json"),
        "tasks": "all",
        "episodes": 2,
        "conditions": CONDITIONS,
        "image_size": 28,
        "workers": 1,
        "calibration_decisions": str(root / "jcac" / "decisions" / "calibration"),
        "calibration_report": str(root / "jcac" / "calibration_report.json"),
        "stress_report": None,
        "context_monitor": None,
        "dev_episodes": 2,
        "dev_first_episode": 2,
        "curve_quantiles": [0.5],
    }
    path = root / "plan.json"
    path.write_text(json.dumps(plan))
    assert main(["study", "declare", str(path)]) == 0
    assert main(["study", "closed-loop-coverage", "--plan", str(path), "--no-progress"]) == 0
    out = root / "study"
    return root, path, json.loads((out / "closed_loop_report.json").read_text())


def test_the_report_covers_every_condition_from_on_policy_references(study):
    root, _, report = study
    fixed = RunBuffer(root / "study" / "runs" / "fixed-h5").decisions()
    assert np.isfinite(fixed["score"].numpy()).all()  # every decision got a reference
    assert sum(r["on_policy"]["n"] for r in report["conditions"].values()) == len(fixed)
    for name in CONDITIONS:
        row = report["conditions"][name]
        assert sum(c["n"] for c in row["by_decision"].values()) == row["on_policy"]["n"]
        aci = row["aci"]  # the deterministic long-run bound holds on any stream, shifted or not
        assert abs((1 - aci["aci_coverage"]) - report["alpha"]) <= aci["bound"] + 1e-12
    assert report["conditions"]["nominal"]["expert_states"]["coverage"] > 0  # beside the expert-state coverage
    text = (root / "study" / "closed_loop_report.md").read_text()
    assert "not conditional" in text and "scored on the steps executed" in text
    assert (root / "study" / "closed_loop_report.png").stat().st_size > 10_000


def test_thresholds_are_frozen_on_the_development_run_and_rules_use_them(study):
    root, _, report = study
    dev = RunBuffer(root / "study" / "dev").decisions()["max_radius"].double().numpy()
    frozen = json.loads((root / "study" / "thresholds.json").read_text())["thresholds"]
    assert {float(q): t for q, t in frozen.items()} == {q: pytest.approx(np.quantile(dev, q)) for q in (0.5, 0.75)}
    rules = report["replanning"]
    assert list(rules) == ["fixed-h5", "replan-q75", "replan-q50"]
    assert list(rules["replan-q50"]["conditions"]) == ["nominal"]  # the curve runs on curve_conditions only
    for name in ("replan-q75", "replan-q50"):
        run = RunBuffer(root / "study" / "runs" / name).decisions()
        over = run["max_radius"] > rules[name]["threshold"]
        assert (run["executed_steps"][over] == 1).all()
        for _condition, row in rules[name]["conditions"].items():
            assert row["paired_vs_fixed"]["pairs"] == row["episodes"] == 4


def test_changed_calibration_scores_are_refused(study, capsys):
    root, path, _ = study
    scores = root / "study" / "calibration_scores.json"
    saved = scores.read_text()
    data = json.loads(saved)
    scores.write_text(json.dumps({**data, "scores": [2 * s for s in data["scores"]]}))
    try:
        assert main(["study", "closed-loop-coverage", "--plan", str(path), "--no-progress"]) == 2
        assert "are not the ones" in capsys.readouterr().err
    finally:
        scores.write_text(saved)


def test_plans_are_checked():
    args = ("out", "policy", "jcac")
    with pytest.raises(ConfigurationError, match="disjoint"):
        ClosedLoopPlan(*args, episodes=3, dev_first_episode=2)
    with pytest.raises(ConfigurationError, match="curve_conditions"):
        ClosedLoopPlan(*args, curve_conditions=("delay@1",))
    with pytest.raises(ConfigurationError, match="distinct"):
        ClosedLoopPlan(*args, curve_quantiles=(0.75,))


def test_the_report_is_the_golden_one(study):
    root = study[0]
    out = root / "study"
    check_report(
        "closed_loop", out / "closed_loop_report.json", root, [root / "policy", root / "jcac"], out / "lock.json"
    )


def test_the_headline_figures_recompute_from_the_compact_tables_with_pandas_alone(study):
    study_tables.assert_headlines_recompute(study[0] / "study", "closed-loop-coverage")


def test_two_of_its_episodes_recollect_as_its_tables_hold_them(study):
    study_tables.assert_two_episodes_recollect(study[0] / "study")
