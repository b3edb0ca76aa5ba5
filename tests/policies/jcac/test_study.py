import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from fabrivla_rl.data import DemoDataset
from fabrivla_rl.errors import CalibrationError
from fabrivla_rl.policies.fabrivla import FabriVLAPolicy
from fabrivla_rl.policies.jcac.decisions import expert_state_decisions, load_decisions, save_decisions
from fabrivla_rl.policies.jcac.heads import ScaleHeadConfig
from fabrivla_rl.studies.jcac.report import run_calibration_study


def test_expert_state_decisions_are_seeded_per_episode(demo_root, tiny_model, tokenizer, tmp_path):
    policy = FabriVLAPolicy(tiny_model, tokenizer)
    ds = DemoDataset(demo_root)
    table = expert_state_decisions(policy, ds, n_exec=3, progress=False)
    again = expert_state_decisions(policy, ds, n_exec=3, progress=False)
    assert torch.equal(table["step"], again["step"]) and torch.equal(table["prefix"], again["prefix"])
    assert len(table) == len(ds.records())  # one decision per episode
    for row in table:
        steps, _ = ds.load_episode(ds.tasks[int(row["task_index"])], int(row["seed"]))
        t = int(row["step"])
        assert steps["has_frame"][t] and t + 3 <= len(steps)
        assert torch.equal(row["reference"], steps["action"][t : t + 3])
    assert table["prefix"].shape[1:] == (3, 4) and table["context"].shape[1:] == (tiny_model.config.width,)
    save_decisions(table, tmp_path / "d", {"split": "test", "n_exec": 3, "policy": "tiny"})
    loaded, meta = load_decisions(tmp_path / "d")
    assert meta["count"] == len(table) and torch.equal(loaded["prefix"], table["prefix"])


def _table(n, first_seed, rng):
    context = torch.tensor(rng.normal(size=(n, 16)), dtype=torch.float32)
    prefix = torch.tensor(rng.uniform(-1, 1, (n, 5, 4)), dtype=torch.float32)
    scale = 0.02 + 0.3 * torch.sigmoid(2 * context[:, :1, None]).expand(n, 5, 4)
    reference = prefix + scale * torch.tensor(rng.standard_t(4, (n, 5, 4)), dtype=torch.float32)
    return TensorDict(
        {
            "task_index": torch.zeros(n, dtype=torch.long),
            "seed": torch.arange(first_seed, first_seed + n),
            "step": torch.zeros(n, dtype=torch.long),
            "prefix": prefix,
            "reference": reference,
            "context": context,
            "state": torch.zeros(n, 8),
        },
        batch_size=[n],
    )


def test_calibration_study_writes_table2(tmp_path):
    rng = np.random.default_rng(0)
    tables = {
        "scale_fit": _table(600, 110_000, rng),
        "dev": _table(200, 100_000, rng),
        "calibration": _table(300, 120_000, rng),
        "test": _table(400, 130_000, rng),
    }
    base = ScaleHeadConfig(context_dim=16, state_dim=8, width=32, layers=1, heads=2, mlp_hidden=32)
    report = run_calibration_study(tables, 0.1, tmp_path, base, tasks=["a-task"], epochs=30, progress=False)
    jcac, glob = report["methods"]["JCAC"], report["methods"]["Global radius"]
    for m in report["methods"].values():
        lo, hi = m["coverage_wilson95"]
        assert lo <= m["coverage"] <= hi and 0.8 < m["coverage"] <= 1.0
    assert jcac["mean_radius"] < glob["mean_radius"] and jcac["global_to_method_mean_radius"] > 1
    assert jcac["pearson_max_radius_vs_max_residual"] > 0.3
    assert np.isnan(glob["pearson_max_radius_vs_max_residual"]) and glob["tighter_than_global_everywhere"] == 0
    for name in (
        "calibration_report.json",
        "calibration_report.md",
        "calibration_report.png",
        "calibration_transformer.json",
    ):
        assert (tmp_path / name).stat().st_size > 100
    assert "| JCAC |" in (tmp_path / "calibration_report.md").read_text()
    from tests.study_tables import assert_headlines_recompute

    assert_headlines_recompute(tmp_path, "jcac")  # Table 2 from tables/scores.parquet, with pandas alone
    report_edited = json.loads((tmp_path / "calibration_report.json").read_text())
    report_edited["methods"]["JCAC"]["coverage"] -= 0.01
    from fabrivla_rl.reproduce.headlines import check_jcac

    assert any(line.startswith("JCAC coverage") for line in check_jcac(tmp_path, report_edited))
    assert json.loads((tmp_path / "calibration_report.json").read_text())["units"] == "env action units"
    tables["test"] = _table(400, 120_000, rng)  # the same episodes as calibration
    with pytest.raises(CalibrationError, match="both the calibration and the test"):
        run_calibration_study(tables, 0.1, tmp_path / "bad", base, tasks=["a-task"], epochs=2, progress=False)


@pytest.mark.parametrize(
    "extra, message",
    [(["--alpha", "1.5"], "alpha must lie strictly between 0 and 1"), ([], "--policy must be one of")],
)
def test_calibrate_cli_errors_are_one_line(tmp_path, extra, message):
    import subprocess
    import sys

    cmd = [
        sys.executable,
        "-m",
        "fabrivla_rl.cli",
        "calibrate",
        "--policy",
        str(tmp_path / "none"),
        "--scale-fit",
        "a",
        "--dev",
        "b",
        "--calibration",
        "c",
        "--test",
        "d",
        "--out",
        str(tmp_path / "o"),
    ]
    result = subprocess.run(cmd + extra, capture_output=True, text=True)
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert message in result.stderr
