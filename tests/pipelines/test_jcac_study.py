"""The two-stage JCAC study on the toy suite: frozen design first, per-task coverage that sums back."""

import json

import pytest

from fabrivla_rl.errors import DataError
from fabrivla_rl.policies.jcac.decisions import load_decisions
from fabrivla_rl.policies.jcac.design import HeadDesign
from fabrivla_rl.studies.jcac.run import design_heads, run_study
from tests import study_tables

QUIET = {"progress": False, "say": lambda *a, **k: None}
GRID = {"transformer": {"standardize": [False, True]}, "mlp": {"sigma_min": [1e-3, 1e-2]}}
PER_TASK = {"scale_fit": 10, "dev": 4, "calibration": 8, "test": 4}


def test_design_is_frozen_first_and_the_study_reports_per_task_coverage(toy_checkpoints, tmp_path):
    out, decisions = tmp_path / "study", tmp_path / "decisions"
    with pytest.raises(DataError, match="jcac-design"):
        run_study(toy_checkpoints[0], out, decisions, per_task=PER_TASK, workers=1, **QUIET)
    design = design_heads(
        toy_checkpoints[0],
        out,
        decisions,
        tasks="all",
        per_task=PER_TASK,
        alpha=0.2,
        image_size=28,
        workers=1,
        grid=GRID,
        **QUIET,
    )
    assert not (decisions / "calibration").exists() and not (decisions / "test").exists()
    assert len(design["selection"]["candidates"]) == 4 and set(design["heads"]) == {"transformer", "mlp"}

    with pytest.raises(DataError, match="another policy"):
        run_study(toy_checkpoints[1], out, decisions, per_task=PER_TASK, workers=1, **QUIET)
    report = run_study(toy_checkpoints[0], out, decisions, per_task=PER_TASK, workers=1, **QUIET)
    # one decision per episode (episodes shorter than H_e have none)
    assert report["n"] == {s: len(load_decisions(decisions / s)[0]) for s in PER_TASK}
    assert all(2 * PER_TASK[s] - 2 <= n <= 2 * PER_TASK[s] for s, n in report["n"].items())
    assert report["head_design"] == design["fingerprint"]
    assert load_decisions(decisions / "calibration")[1]["head_design"] == design["fingerprint"]
    for method in report["methods"].values():
        per_task = method["per_task"]
        assert sum(r["n"] for r in per_task.values()) == report["n"]["test"]
        weighted = sum(r["coverage"] * r["n"] for r in per_task.values()) / report["n"]["test"]
        assert weighted == pytest.approx(method["coverage"])
    assert 0 <= report["context_shift"]["test_flagged"] <= 1
    assert (out / "radius_by_task.png").exists() and (out / "context_shift.png").exists()
    assert "Coverage per task" in (out / "calibration_report.md").read_text()
    study_tables.assert_headlines_recompute(out, "jcac")  # Table 2 from its committed-form table

    # the study in another folder, reading the frozen design where stage 1 wrote it (jcac-study --design)
    elsewhere = tmp_path / "artifact"
    again = run_study(toy_checkpoints[0], elsewhere, decisions, per_task=PER_TASK, workers=1, design_from=out, **QUIET)
    assert (elsewhere / "head_design.json").read_bytes() == (out / "head_design.json").read_bytes()
    assert again["methods"]["JCAC"]["coverage"] == report["methods"]["JCAC"]["coverage"]
    other = HeadDesign.load(elsewhere / "head_design.json")
    other.heads["transformer"]["standardize"] = not other.heads["transformer"]["standardize"]
    other.save(elsewhere / "head_design.json")  # a valid design, other choices
    with pytest.raises(DataError, match="another design"):  # an artifact keeps the design it was calibrated under
        run_study(toy_checkpoints[0], elsewhere, decisions, per_task=PER_TASK, workers=1, design_from=out, **QUIET)

    edited = json.loads((out / "head_design.json").read_text())
    edited["heads"]["transformer"]["standardize"] = not edited["heads"]["transformer"]["standardize"]
    (out / "head_design.json").write_text(json.dumps(edited))
    with pytest.raises(DataError, match="edited after it was frozen"):
        run_study(toy_checkpoints[0], out, decisions, per_task=PER_TASK, workers=1, **QUIET)
