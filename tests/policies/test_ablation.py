"""The §5.4 ablation study at tiny size: paired training, paired evaluation, honest gates."""

import json

import pytest

from fabrivla_rl.cli import main
from fabrivla_rl.collectors import DemoConfig, collect_demos
from fabrivla_rl.policies.fabrivla import load_policy
from tests import study_tables
from tests.golden.reports import check_report

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def heldout_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("heldout")
    collect_demos(
        DemoConfig(("reach-v3", "button-press-v3"), episodes=1, split="dev", image_size=28, image_stride=2, workers=0),
        root,
        progress=False,
    )
    return root


def test_ablation_study_pairs_variants_reports_the_gates_and_the_golden_report(
    demo_root, heldout_root, tmp_path, capsys
):
    plan = {
        "study": "ablation",
        "out": str(tmp_path / "ablation"),
        "data": str(demo_root),
        "heldout": str(heldout_root),
        "config": "tiny",
        "seeds": [0],
        "steps": 6,
        "batch_size": 4,
        "eval_episodes": 1,
        "n_boot": 200,
    }
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(plan))
    assert main(["study", "ablation", "--plan", str(path), "--no-progress"]) == 0
    out = tmp_path / "ablation"
    report = json.loads((out / "ablation_report.json").read_text())
    assert set(report["variants"]) == {"full", "no_gated_sa", "no_fusion"}
    for name, row in report["variants"].items():
        run = out / "runs" / f"{name}-seed0"
        record = json.loads((run / "train.json").read_text())
        # the report's held-out error is the trainer's (same samples, same noise), recomputed from the checkpoint
        assert row["heldout_prefix_mae"] == pytest.approx(record["heldout_prefix_mae_policy"], rel=1e-5)
        assert row["episodes"] == 2 and row["successes"] == round(sum(record["closed_loop_success"].values()))
        model = load_policy(run / "checkpoint")
        assert (
            row["gates"] == [[pytest.approx(float(b.gate.detach())) for b in model.head.blocks]]
            if name != "no_gated_sa"
            else row["gates"] == [[]]
        )
    assert not load_policy(out / "runs" / "no_fusion-seed0" / "checkpoint").config.fusion
    full, ablated = (report["variants"][v] for v in ("full", "no_gated_sa"))
    assert full["parameters"] > ablated["parameters"]
    for name, comparison in report["vs_full"].items():
        s = comparison["success"]
        v = report["variants"][name]
        assert (
            s["n"] == 2 and s["discordant"]["only_b"] - s["discordant"]["only_a"] == v["successes"] - full["successes"]
        )
        d = comparison["heldout_prefix_mae"]
        assert d["mean"] == pytest.approx(
            v["heldout_prefix_mae"] - full["heldout_prefix_mae"], abs=1e-6
        )  # float32 sums
    # six steps leave the gates near their initial 0: the report must say the two models are nearly the same
    assert full["max_abs_gate"] < 0.05 and any("nearly the same model" in n for n in report["notes"])
    check_report("ablation", out / "ablation_report.json", tmp_path, [out / "runs"])
    study_tables.assert_headlines_recompute(out, "ablation")  # its success counts, from its tables alone
    md = (out / "ablation_report.md").read_text()
    assert (
        "nearly the same model" in md and "| no_fusion |" in md and (out / "ablation_report.png").stat().st_size > 5000
    )
    capsys.readouterr()
    # resumable: a second run reuses every trained variant
    assert main(["study", "ablation", "--plan", str(path), "--no-progress"]) == 0
    assert capsys.readouterr().out.count("trained already") == 3


def test_an_unknown_variant_is_refused_in_one_line(tmp_path, capsys):
    path = tmp_path / "plan.json"
    path.write_text(
        json.dumps(
            {"study": "ablation", "out": str(tmp_path), "data": "x", "heldout": "y", "variants": ["full", "no_head"]}
        )
    )
    assert main(["study", "ablation", "--plan", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no_head" in err[0]
