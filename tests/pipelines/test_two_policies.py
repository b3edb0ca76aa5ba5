"""JCAC on two policy classes through one code path: FabriVLA and TorchRL's TinyVLA (tiny, untrained)."""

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
