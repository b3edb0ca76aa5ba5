"""JCAC on two policy classes through one code path: FabriVLA and TorchRL's TinyVLA (tiny, untrained)."""

import json
import math

import pytest
import torch
from tensordict.nn import TensorDictSequential
from torchrl.modules import TinyVLA

from fabrivla_rl.collectors import CollectConfig, RunBuffer, build_plan, collect
from fabrivla_rl.collectors.expert_states import ExpertStateBuild, build_expert_state_decisions
from fabrivla_rl.errors import DataError
from fabrivla_rl.policies.jcac import Calibration, JCACModule, load_head
from fabrivla_rl.policies.loading import load_collection_policy
from fabrivla_rl.policies.tinyvla import TinyVLAPolicy, loaded_tinyvla
from fabrivla_rl.studies.jcac.report import run_calibration_study
from fabrivla_rl.studies.jcac.run import _base_config
from tests.toy_suite import REFERENCE, TASKS

SPLITS = {"scale_fit": 10, "dev": 4, "calibration": 8, "test": 4}
QUIET = dict(progress=False, say=lambda *a, **k: None)


def _tinyvla():
    torch.manual_seed(0)
    return TinyVLAPolicy(
        TinyVLA(action_dim=2, chunk_size=6, hidden_dim=24), camera="top", n_exec=4, image_size=28, state_dim=2
    )


def _jcac(loaded, root):
    """Expert-state decisions, scale heads, calibration: the code path of the JCAC study, unchanged."""
    tables = {}
    for split, episodes in SPLITS.items():
        build = ExpertStateBuild(
            REFERENCE,
            TASKS,
            split,
            episodes,
            n_exec=loaded.n_exec,
            cameras=tuple(loaded.cameras),
            image_size=28,
            render_preset="legacy",
        )
        tables[split] = build_expert_state_decisions(loaded, build, root / "decisions" / split, workers=1, **QUIET)
    report = run_calibration_study(
        tables,
        0.1,
        root / "jcac",
        _base_config(tables["scale_fit"], loaded.n_exec),
        tasks=list(TASKS),
        policy_fingerprint=loaded.fingerprint,
        epochs=3,
        progress=False,
    )
    return tables, report


@pytest.fixture(scope="module")
def fitted(toy_checkpoints, tmp_path_factory):
    root = tmp_path_factory.mktemp("two_policies")
    fabrivla = load_collection_policy(toy_checkpoints[0])
    tiny = loaded_tinyvla(_tinyvla(), REFERENCE)
    return {
        "fabrivla": (fabrivla, *_jcac(fabrivla, root / "fabrivla")),
        "tinyvla": (tiny, *_jcac(tiny, root / "tinyvla")),
        "root": root,
    }


def test_jcac_fits_and_calibrates_on_both_policy_classes_with_their_own_contexts(fitted):
    widths = {}
    for name in ("fabrivla", "tinyvla"):
        loaded, tables, report = fitted[name]
        widths[name] = tables["scale_fit"]["context"].shape[-1]
        jcac = report["methods"]["JCAC"]
        assert math.isfinite(jcac["q_hat"]) and 0 <= jcac["coverage"] <= 1
        artifact = Calibration.load(fitted["root"] / name / "jcac" / "calibration_transformer.json")
        assert artifact.policy_fingerprint == loaded.fingerprint
    assert widths["tinyvla"] == 24 and widths["fabrivla"] != 24  # TinyVLA's fused trunk feature is its context
    assert fitted["tinyvla"][0].fingerprint.startswith("tinyvla:")


def test_the_calibrated_set_attaches_to_tinyvla_in_closed_loop_and_refuses_the_other_policy(fitted, tmp_path):
    loaded, _, _ = fitted["tinyvla"]
    path = fitted["root"] / "tinyvla" / "jcac" / "calibration_transformer.json"
    calibration = Calibration.load(path)
    head, _ = load_head(fitted["root"] / "tinyvla" / "jcac" / "heads" / "transformer")
    policy = TensorDictSequential(loaded.module, JCACModule(head, calibration))
    plan = build_plan(REFERENCE, list(TASKS), 1)
    config = CollectConfig(image_size=28, workers=1, n_exec=4, cameras=("top",), thumbnail_size=8)
    collect(plan, tmp_path / "run", policy, config, progress=False)
    radius = RunBuffer(tmp_path / "run").decisions()["max_radius"]
    assert len(radius) and torch.isfinite(radius).all() and (radius > 0).all()
    with pytest.raises(DataError, match="fitted on policy"):
        calibration.check_policy(fitted["fabrivla"][0].fingerprint)


def _train_tinyvla(demos, out, *extra):
    from fabrivla_rl.cli import main

    args = ["train", "--policy-class", "tinyvla", "--data", demos["scale_fit"], "--out", str(out)]
    return main(args + ["--batch-size", "8", "--checkpoint-every", "10", "--no-progress", *extra])


def test_tinyvla_trains_from_the_cli_resumes_exactly_and_runs_as_a_policy(toy_demos, tmp_path, capsys):
    from safetensors.torch import load_file

    from fabrivla_rl.policies.fabrivla.train_logs import read_csv_scalars

    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert _train_tinyvla(toy_demos, whole, "--steps", "30", "--heldout", toy_demos["dev"]) == 0
    report = json.loads((whole / "train.json").read_text())
    assert report["policy_class"] == "tinyvla" and report["step"] == 30
    assert report["final_loss_mean_last_50"] < report["first_loss"]
    assert math.isfinite(report["heldout_prefix_mae_policy"]) and report["heldout_prefix_mae_policy"] > 0
    assert sorted(read_csv_scalars(whole, "loss")) == list(range(1, 31))
    # killed after its step-10 checkpoint and resumed: the same weights as the run that was never stopped
    assert _train_tinyvla(toy_demos, cut, "--steps", "10") == 0
    loss_log = cut / "logs" / "train" / "scalars" / "loss.csv"
    with loss_log.open("a") as log:  # what a run killed after step 12 logged past its checkpoint, torn
        log.write("11,9.5\n12,9.5\n13,")
    assert _train_tinyvla(toy_demos, cut, "--steps", "30", "--resume") == 0
    steps = [int(line.split(",")[0]) for line in loss_log.read_text().splitlines()]
    assert steps == list(range(1, 31)) and read_csv_scalars(cut, "loss")[11] != 9.5  # each step once
    a, b = (
        load_file(str(whole / "checkpoint" / "model.safetensors")),
        load_file(str(cut / "checkpoint" / "model.safetensors")),
    )
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # the checkpoint is a --policy like a FabriVLA one: same fingerprint for the same files, a collection runs
    loaded = load_collection_policy(str(whole / "checkpoint"))
    assert loaded.fingerprint == load_collection_policy(str(cut / "checkpoint")).fingerprint
    assert loaded.fingerprint.startswith("tinyvla:") and loaded.cameras == ("top",) and loaded.suite == REFERENCE
    assert load_collection_policy(str(whole / "checkpoint"), n_exec=2).fingerprint != loaded.fingerprint
    plan = build_plan(REFERENCE, list(TASKS), 1)
    config = CollectConfig(image_size=28, workers=1, n_exec=loaded.n_exec, cameras=loaded.cameras, thumbnail_size=8)
    collect(plan, tmp_path / "run", loaded.module, config, progress=False)
    actions = RunBuffer(tmp_path / "run").decisions()["prefix"]
    assert len(actions) and torch.isfinite(actions).all() and actions.abs().sum() > 0
    # the compact export (bf16 weights, no optimiser state) is checked on held-out demonstrations
    from fabrivla_rl.cli import main

    compact = tmp_path / "compact"
    assert main(["export-policy", str(whole / "checkpoint"), str(compact), "--heldout", toy_demos["dev"]]) == 0
    assert {p.name for p in compact.iterdir()} == {"tinyvla.json", "model.safetensors", "export.json", ".digest"}
    export = json.loads((compact / "export.json").read_text())
    assert abs(export["mae_after"] - export["mae_before"]) <= 0.02 * export["mae_before"]
    assert load_collection_policy(str(compact)).fingerprint.startswith("tinyvla:")
    # FabriVLA's settings are refused for a TinyVLA run, in one line, before anything is written
    capsys.readouterr()
    assert _train_tinyvla(toy_demos, tmp_path / "refused", "--euler-steps", "3") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "euler_steps" in err.replace("-", "_") and "FabriVLA only" in err
    assert not (tmp_path / "refused").exists()
    args = ["train", "--data", toy_demos["scale_fit"], "--out", str(tmp_path / "refused"), "--action-noise", "0.1"]
    assert main(args) == 2 and "tinyvla only" in capsys.readouterr().err
