"""The pipelines behind calibrate, collect and eval, with the bugs they once had pinned."""

import json

import pytest
import torch

from fabrivla_rl.collectors import CollectConfig
from fabrivla_rl.data import RunBuffer
from fabrivla_rl.errors import ConfigurationError, DataError
from fabrivla_rl.pipelines.evaluation import evaluate_policy
from fabrivla_rl.policies.jcac import Calibration
from fabrivla_rl.policies.jcac.decisions import load_decisions
from fabrivla_rl.policies.loading import load_collection_policy
from fabrivla_rl.studies.jcac.calibrate import calibrate_policy
from tests.toy_suite import REFERENCE

QUIET = dict(progress=False, say=lambda *a, **k: None)


@pytest.fixture(scope="module")
def calibrated(toy_demos, toy_checkpoints, tmp_path_factory):
    """Checkpoint A calibrated, then checkpoint B into the same directory."""
    out = tmp_path_factory.mktemp("calibration")
    a, b = toy_checkpoints
    calibrate_policy(a, toy_demos, out, epochs=3, **QUIET)
    decisions_a = {s: load_decisions(out / "decisions" / s)[0].to_tensordict() for s in ("calibration", "test")}
    artifact_a = Calibration.load(out / "calibration_transformer.json")
    calibrate_policy(b, toy_demos, out, epochs=3, **QUIET)
    return out, decisions_a, artifact_a


def test_calibrate_rebuilds_cached_decisions_made_by_another_checkpoint(calibrated, toy_checkpoints, toy_demos):
    out, decisions_a, artifact_a = calibrated
    b_fingerprint = load_collection_policy(toy_checkpoints[1]).fingerprint
    for split, table_a in decisions_a.items():
        table_b, meta = load_decisions(out / "decisions" / split)
        assert meta["policy_fingerprint"] == b_fingerprint != artifact_a.policy_fingerprint
        assert torch.equal(table_a["seed"], table_b["seed"])  # the same states ...
        assert not torch.equal(table_a["prefix"], table_b["prefix"])  # ... queried by the other policy
    said = []
    calibrate_policy(
        toy_checkpoints[1], toy_demos, out, epochs=3, progress=False, say=lambda line, **_: said.append(line)
    )
    assert sum("reusing" in line for line in said) == 4  # the same policy reuses its own decisions


def test_calibrate_rebuilds_decisions_made_at_another_h_e(calibrated, toy_checkpoints, toy_demos, tmp_path):
    calibrate_policy(toy_checkpoints[1], toy_demos, tmp_path, epochs=2, n_exec=2, **QUIET)
    table, meta = load_decisions(tmp_path / "decisions" / "test")
    assert meta["n_exec"] == 2 and table["prefix"].shape[1:] == (2, 2)
    assert meta["policy_fingerprint"].endswith(":n_exec=2")


def test_jcac_refuses_a_calibration_fitted_on_another_policy(calibrated, toy_checkpoints):
    out, _, _ = calibrated
    a, b = toy_checkpoints
    artifact = str(out / "calibration_transformer.json")  # fitted on B
    loaded = load_collection_policy(b, jcac=artifact)
    assert loaded.label.endswith(f"+ JCAC {artifact}")
    with pytest.raises(DataError, match="fitted on policy fabrivla:"):
        load_collection_policy(a, jcac=artifact)
    with pytest.raises(DataError, match="n_exec=2"):  # the same weights at another H_e
        load_collection_policy(b, jcac=artifact, n_exec=2)
    raw = json.loads((out / "calibration_transformer.json").read_text())
    old = out / "v1.json"
    old.write_text(json.dumps({k: v for k, v in raw.items() if k != "policy_fingerprint"} | {"version": 1}))
    with pytest.raises(DataError, match="records no policy identity"):
        load_collection_policy(b, jcac=str(old))


def test_collect_options_apply_to_checkpoints_or_are_refused(toy_checkpoints):
    a = toy_checkpoints[0]
    with pytest.raises(ConfigurationError, match="noise_std applies to the scripted expert only"):
        load_collection_policy(a, noise_std=0.3)
    with pytest.raises(ConfigurationError, match="trained on cameras"):
        load_collection_policy(a, cameras=("side",))
    assert load_collection_policy(a, cameras=("top",)).cameras == ("top",)  # the same cameras are fine
    short = load_collection_policy(a, n_exec=2)
    assert short.n_exec == 2 and short.fingerprint.endswith(":n_exec=2")
    assert short.fingerprint != load_collection_policy(a).fingerprint
    from tests.toy_suite import PointMassEnv

    td = PointMassEnv("reach-left", image_size=(28, 28)).reset()
    assert short.module(td)["action"].shape == (2, 2)
    with pytest.raises(ConfigurationError, match="must be in 1..H"):
        load_collection_policy(a, n_exec=99)


def test_eval_reports_the_integration_steps_of_the_policy(toy_checkpoints, tmp_path):
    config = CollectConfig(image_size=28, workers=1, max_episode_steps=8)
    report = evaluate_policy(toy_checkpoints[0], tmp_path / "policy", config, tasks="reach-left", episodes=1, **QUIET)
    assert report["integration_steps"] == 10  # the tiny config's N, not the paper's 50
    assert report["n_exec"] == 4 and report["horizon"] == 8 and report["suite"] == "toy"
    expert = evaluate_policy(
        "expert", tmp_path / "expert", config, suite=REFERENCE, tasks="reach-left", episodes=1, **QUIET
    )
    assert expert["integration_steps"] is None and expert["n_exec"] == 1


def test_a_policy_runs_on_its_own_frames_by_default_and_another_preset_warns_once(toy_checkpoints, tmp_path):
    said = []

    def say(line, **_):
        said.append(line)

    default = CollectConfig(image_size=28, workers=1, max_episode_steps=4)  # no preset asked for
    evaluate_policy(
        toy_checkpoints[0], tmp_path / "a", default, tasks="reach-left", episodes=1, progress=False, say=say
    )
    assert not [line for line in said if line.startswith("warning:")]
    assert RunBuffer(tmp_path / "a" / "run").settings()["render_preset"] == "legacy"  # the checkpoint's frames
    asked = CollectConfig(image_size=28, workers=1, max_episode_steps=4, render_preset="fast")
    evaluate_policy(toy_checkpoints[0], tmp_path / "b", asked, tasks="reach-left", episodes=1, progress=False, say=say)
    warnings = [line for line in said if line.startswith("warning:")]
    assert len(warnings) == 1 and "trained on 'legacy' frames" in warnings[0] and "'fast'" in warnings[0]
    assert RunBuffer(tmp_path / "b" / "run").settings()["render_preset"] == "fast"
