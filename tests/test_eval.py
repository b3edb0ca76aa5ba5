import json

import pytest

from fabrivla_rl.analysis.success import success_summary
from fabrivla_rl.cli import main
from fabrivla_rl.envs.suites.mt50 import TASKS, TIERS


def test_success_summary_averages_tiers_and_gives_wilson_intervals():
    outcomes = {t: [True, True] for t in TIERS["easy"]} | {t: [False, True] for t in TASKS if t not in TIERS["easy"]}
    s = success_summary(outcomes, TIERS)
    assert s["groups"]["easy"]["rate"] == 1.0 and s["groups"]["hard"]["rate"] == 0.5
    assert s["average_of_groups"] == pytest.approx((1.0 + 0.5 * 3) / 4)
    lo, hi = s["tasks"]["reach-v3"]["wilson95"]
    assert 0.3 < lo < 0.5 and hi == pytest.approx(1.0)
    assert "average_of_groups" not in success_summary({"reach-v3": [True]}, TIERS)


def test_eval_cli_with_the_expert(tmp_path, capsys):
    assert (
        main(
            [
                "eval",
                "--policy",
                "expert",
                "--tasks",
                "reach-v3,push-v3",
                "--profile",
                "quick",
                "--out",
                str(tmp_path),
                "--no-progress",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "estimated at most" in out.splitlines()[0]
    report = json.loads((tmp_path / "eval.json").read_text())
    assert report["tasks"]["reach-v3"]["episodes"] == 1 and report["tasks"]["reach-v3"]["rate"] == 1.0
    assert (tmp_path / "eval.png").stat().st_size > 1000
    assert main(["eval", "--policy", "expert", "--tasks", "reach-v3", "--profile", "slow", "--out", str(tmp_path)]) == 2
