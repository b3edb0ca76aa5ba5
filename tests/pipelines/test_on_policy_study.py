"""The on-policy JCAC study on the toy suite: declared, run, calibrated, reported; bad plans refused."""

import json
import shutil

import numpy as np
import pytest

from fabrivla_rl.cli import main
from fabrivla_rl.data import RunBuffer
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.policies.jcac.conformal import ON_POLICY, Calibration, conformal_quantile
from fabrivla_rl.policies.jcac.on_policy import drawn_rows
from fabrivla_rl.studies.jcac.calibrate import calibrate_policy
from fabrivla_rl.studies.on_policy.plan import OnPolicyPlan
from tests import study_tables
from tests.golden.reports import reseed

QUIET = {"progress": False, "say": lambda *a, **k: None}
CONDITIONS = ["nominal", "tests.toy_suite:scaled@0.5"]
WINDOW = 4


@pytest.fixture(scope="module")
def study(toy_checkpoints, toy_demos, tmp_path_factory):
    root = tmp_path_factory.mktemp("on_policy")
    reseed()
    policy = root / "policy"
    shutil.copytree(toy_checkpoints[0], policy)
    calibrate_policy(str(policy), toy_demos, root / "jcac", epochs=3, **QUIET)
    from fabrivla_rl.policies.context_shift import ContextShiftMonitor
    from fabrivla_rl.policies.jcac.decisions import load_decisions

    monitor = ContextShiftMonitor(k=3).fit(load_decisions(root / "jcac" / "decisions" / "scale_fit")[0]["context"])
    monitor.calibrate(load_decisions(root / "jcac" / "decisions" / "dev")[0]["context"], alpha=0.5)
    monitor.save(root / "monitor")
    plan = {
        "study": "on-policy-jcac",
        "out": str(root / "study"),
        "policy": str(policy),
        "jcac": str(root / "jcac" / "calibration_transformer.json"),
        "calibration_decisions": str(root / "jcac" / "decisions" / "calibration"),
        "tasks": "all",
        "split": "train",  # the toy suite's largest split: 10 fixed layouts per task
        "conditions": CONDITIONS,
        "window": WINDOW,
        "episodes": 1,
        "first_episode": 0,
        "calibration_episodes": 5,
        "calibration_first_episode": 1,
        "test_episodes": 3,
        "test_first_episode": 6,
        "fit_episodes": 1,
        "fit_first_episode": 9,
        "image_size": 28,
        "workers": 1,
        "n_boot": 100,
        "replan_quantile": 0.5,
        "replan_monitor": str(root / "monitor"),
    }
    path = root / "plan.json"
    path.write_text(json.dumps(plan))
    assert main(["study", "on-policy-jcac", "--plan", str(path), "--no-progress"]) == 0
    return root, json.loads((root / "study" / "on_policy_report.json").read_text())


def test_the_on_policy_artifact_is_the_conformal_quantile_of_its_drawn_decisions(study):
    root, report = study
    for condition, slug in zip(CONDITIONS, ("nominal", "tests.toy_suite_scaled_0.5")):
        art = Calibration.load(root / "study" / f"calibration_on_policy_{slug}.json")
        assert art.distribution == ON_POLICY and art.condition == condition and "U{0..3}" in art.decision_law
        rows = drawn_rows(RunBuffer(root / "study" / "runs" / slug / "calibration").decisions(), WINDOW)
        assert art.n == len(rows) == int((rows["decision"] < WINDOW).sum())  # one drawn decision per episode
        assert art.q_hat == pytest.approx(conformal_quantile(rows["score"].double(), 0.1))
        assert (
            art.policy_fingerprint
            == Calibration.load(root / "jcac" / "calibration_transformer.json").policy_fingerprint
        )
        row = report["conditions"][condition]
        assert row["sets"]["on-policy"]["q_hat"] == pytest.approx(art.q_hat)
        # the held-out population coverage is the one recomputed from the test run
        test = drawn_rows(RunBuffer(root / "study" / "runs" / slug / "test").decisions(), WINDOW)
        population = row["sets"]["on-policy"]["population"]
        assert population["n"] == len(test)
        assert population["covered"] == int((test["score"].double() <= art.q_hat).sum())
        lo, hi = population["wilson95"]
        assert lo <= population["coverage"] <= hi
        aci = row["sets"]["on-policy"]["aci"]  # the deterministic long-run bound holds on any stream
        assert abs((1 - aci["coverage"]) - report["alpha"]) <= aci["bound"] + 1e-12
        assert 0 <= population["vacuous_share"] <= population["spanning_entry_share"] <= 1
    assert "on-policy (clean)" in report["conditions"][CONDITIONS[1]]["sets"]
    # the refit head: fitted on the fit episodes only, its q̂ the quantile of the rescored calibration decisions
    from fabrivla_rl.policies.jcac import load_head
    from fabrivla_rl.policies.jcac.on_policy import rescored
    from fabrivla_rl.studies.on_policy.report import REFIT

    head, _ = load_head(root / "study" / "heads" / "transformer")
    refit = Calibration.load(root / "study" / "calibration_on_policy_refit_nominal.json")
    rows = rescored(
        drawn_rows(RunBuffer(root / "study" / "runs" / "nominal" / "calibration").decisions(), WINDOW), head
    )
    assert refit.q_hat == pytest.approx(conformal_quantile(rows["score"].double(), 0.1))
    assert refit.fit_fingerprint is not None and report["conditions"]["nominal"]["sets"][REFIT]["q_hat"] == refit.q_hat
    assert "ranking_refit" in report["conditions"]["nominal"]


def test_ranking_episodes_run_out_with_a_reference_everywhere(study):
    root, report = study
    ranking = RunBuffer(root / "study" / "runs" / "nominal" / "ranking")
    table = ranking.decisions()
    assert np.isfinite(table["score"].numpy()).all()
    rows = report["conditions"]["nominal"]["ranking"]
    assert rows["episodes"] == len(ranking.episode_rows()) == 2
    assert set(rows["scores"]) == {"raw_max_radius", "risk:expert-state", "risk:on-policy", "task_only"}
    text = (root / "study" / "on_policy_report.md").read_text()
    assert "Population" in text and "comparable" in text
    assert (root / "study" / "on_policy_report.png").stat().st_size > 10_000


def test_a_rerun_resumes_and_a_changed_plan_is_refused(study, capsys):
    root, report = study
    path = root / "plan.json"
    assert main(["study", "on-policy-jcac", "--plan", str(path), "--no-progress"]) == 0
    again = json.loads((root / "study" / "on_policy_report.json").read_text())
    assert again["conditions"]["nominal"]["sets"] == report["conditions"]["nominal"]["sets"]
    plan = json.loads(path.read_text())
    plan["window"] = 5
    path.write_text(json.dumps(plan))
    capsys.readouterr()
    assert main(["study", "on-policy-jcac", "--plan", str(path), "--no-progress"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_plans_with_overlapping_splits_are_refused():
    with pytest.raises(ConfigurationError, match="share layouts"):
        OnPolicyPlan("o", "p", "j", calibration_first_episode=0, episodes=3)
    with pytest.raises(ConfigurationError, match="not among the plan's conditions"):
        OnPolicyPlan("o", "p", "j", sizes={"delay@1": {"test": 3}})


def test_replanning_rules_run_on_the_clean_ranking_items_and_fire_where_they_say(study):
    root, report = study
    rules = report["replanning"]
    assert list(rules) == ["fixed", "replan-radius-q50", "replan-context"]
    threshold = float(rules["replan-radius-q50"]["trigger"].split("> ")[1].split(" ")[0])
    radius = RunBuffer(root / "study" / "runs" / "nominal" / "replan-radius-q50").decisions()
    cut = radius["max_radius"] > threshold + 1e-3  # the trigger's text rounds the threshold
    assert cut.any() and (radius["executed_steps"][cut] == 1).all()
    for name in ("replan-radius-q50", "replan-context"):
        assert rules[name]["paired_vs_fixed"]["pairs"] == rules["fixed"]["episodes"] == 2
    from fabrivla_rl.policies.context_shift import ContextShiftMonitor

    context = RunBuffer(root / "study" / "runs" / "nominal" / "replan-context").decisions()
    _, flags = ContextShiftMonitor.load(root / "monitor").flag(context["context"])
    assert flags.any() and (context["executed_steps"].numpy()[flags] == 1).all()
    assert rules["fixed"]["short_prefixes"] == 0


def test_the_headline_figures_recompute_from_the_compact_tables_with_pandas_alone(study):
    study_tables.assert_headlines_recompute(study[0] / "study", "on-policy-jcac")


def test_two_of_its_episodes_recollect_as_its_tables_hold_them(study):
    study_tables.assert_two_episodes_recollect(study[0] / "study")
