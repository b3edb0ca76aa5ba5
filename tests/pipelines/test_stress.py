"""A small stress study on the toy suite: declared, run, reported; refused when anything changed."""

import json
import shutil

import pytest

from fabrivla_rl.cli import main
from fabrivla_rl.reproduce import headlines
from fabrivla_rl.studies.jcac.calibrate import calibrate_policy
from fabrivla_rl.studies.stress.plan import StressPlan
from fabrivla_rl.studies.stress.run import run_stress
from tests.golden.reports import check_report, reseed

QUIET = {"progress": False, "say": lambda *a, **k: None}
CONDITIONS = ["nominal", "brightness@0.6", "state-noise@0.05", "delay@1", "tests.toy_suite:scaled@0.5"]


@pytest.fixture(scope="module")
def declared(toy_checkpoints, toy_demos, tmp_path_factory):
    root = tmp_path_factory.mktemp("stress")
    reseed()  # the golden report's inputs, whatever ran before
    policy = root / "policy"
    shutil.copytree(toy_checkpoints[0], policy)
    calibrate_policy(str(policy), toy_demos, root / "jcac", epochs=3, **QUIET)
    plan = {
        "out": str(root / "study"),
        "policy": str(policy),
        "jcac": str(root / "jcac" / "calibration_transformer.json"),
        "tasks": "all",
        "episodes": 3,
        "conditions": CONDITIONS,
        "image_size": 28,
        "coverage_episodes": 3,
        "n_boot": 200,
        "workers": 1,
    }
    path = root / "plan.json"
    path.write_text(json.dumps(plan))
    assert main(["study", "declare", str(path)]) == 0
    return root, path


def test_a_small_stress_run_reports_every_condition(declared):
    root, path = declared
    report = run_stress(StressPlan.load(path), **QUIET)
    assert list(report["conditions"]) == CONDITIONS
    for _name, row in report["conditions"].items():
        assert row["episodes"] == 6  # 2 tasks x 3 episodes
        auroc = row["auroc_max_radius"]
        assert auroc["defined"] == (0 < row["successes"] < row["episodes"])  # one class: "not defined", no crash
        assert row["decision_max_radius"]["mean"] > 0
    coverage = report["conditions"]
    assert coverage["brightness@0.6"]["coverage"]["applies"] and coverage["delay@1"]["coverage"]["applies"] is False
    assert coverage["nominal"]["coverage"]["n"] == coverage["state-noise@0.05"]["coverage"]["n"] >= 4
    assert coverage["nominal"]["success_drop_points"] == 0
    assert (root / "study" / "stress_report.png").exists()
    assert "brightness@0.6" in (root / "study" / "stress_report.md").read_text()
    assert headlines.check_stress(root / "study", report) == []  # its headline figures, from its tables alone
    from fabrivla_rl.reproduce import Entry
    from fabrivla_rl.reproduce.rerender import rerender_problems

    entry = Entry("stress", ["study", "stress", "--plan", str(path)], "study")
    assert rerender_problems(entry, root / "study") == []  # the report follows from its tables, re-rendered
    edited = json.loads((root / "study" / "stress_report.json").read_text())
    edited["conditions"]["nominal"]["successes"] += 1
    (root / "study" / "stress_report.json").write_text(json.dumps(edited))
    try:
        assert rerender_problems(entry, root / "study") == [
            f"stress: nominal (episodes, successes): (6, {report['conditions']['nominal']['successes']}) from the "
            f"tables, (6, {edited['conditions']['nominal']['successes']}) in the report"
        ]  # the headline figure that changed, named
        edited["conditions"]["nominal"]["successes"] -= 1
        edited["conditions"]["nominal"]["decision_max_radius"]["p90"] += 1.0  # not a headline: re-rendered
        (root / "study" / "stress_report.json").write_text(json.dumps(edited))
        assert rerender_problems(entry, root / "study") == [
            "stress: its report does not follow from its committed tables (re-rendered with the stress study's code)"
        ]
    finally:
        (root / "study" / "stress_report.json").write_text(json.dumps(report, indent=2))
    from fabrivla_rl.reproduce.recollect import pick, recollect_problems

    assert recollect_problems(entry, root / "study") == []  # two plan items re-collected: the committed rows
    table = root / "study" / "tables" / "run.episodes.parquet"
    kept = table.read_bytes()
    import pyarrow as pa
    import pyarrow.parquet as pq

    committed = pq.read_table(table)
    episodes = committed.to_pandas()
    [(_, _, row), _] = pick(root / "study")[0]  # the episodes --check re-collects (the shortest)
    episodes.loc[row, "decisions"] += 1  # what a changed executor would do to a row
    edited = pa.Table.from_pandas(episodes, preserve_index=False).replace_schema_metadata(committed.schema.metadata)
    pq.write_table(edited, table)
    try:
        [problem] = recollect_problems(entry, root / "study")
        assert problem.startswith("stress: run: episode ") and ": decisions re-collected " in problem
    finally:
        table.write_bytes(kept)


def test_the_report_is_the_golden_one(declared):
    root, path = declared
    run_stress(StressPlan.load(path), **QUIET)  # resumes the run above (or runs it, when alone)
    study = root / "study"
    check_report("stress", study / "stress_report.json", root, [root / "policy", root / "jcac"], study / "lock.json")


def test_the_study_refuses_to_run_after_the_plan_policy_or_calibration_changed(declared, toy_checkpoints, capsys):
    root, path = declared
    plan = json.loads(path.read_text())
    changed = root / "changed.json"
    changed.write_text(json.dumps({**plan, "episodes": 4}))
    assert main(["study", "stress", "--plan", str(changed), "--no-progress"]) == 2
    assert "the plan changed since this study was declared" in capsys.readouterr().err
    artifact = json.loads((root / "jcac" / "calibration_transformer.json").read_text())
    (root / "jcac" / "calibration_transformer.json").write_text(
        json.dumps({**artifact, "q_hat": artifact["q_hat"] * 2})
    )
    try:
        assert main(["study", "stress", "--plan", str(path), "--no-progress"]) == 2
        assert "the calibration changed" in capsys.readouterr().err
    finally:
        (root / "jcac" / "calibration_transformer.json").write_text(json.dumps(artifact))
    weights = root / "policy" / "model.safetensors"
    original = weights.read_bytes()
    shutil.copy(f"{toy_checkpoints[1]}/model.safetensors", weights)
    try:
        assert main(["study", "stress", "--plan", str(path), "--no-progress"]) == 2
        assert "the policy" in capsys.readouterr().err
    finally:
        weights.write_bytes(original)
