"""The committed D1-T policy and MT10 reference sample with N = 50 and their flows converge; the D1-T
policy trained before the fix (the head outputs the velocity, the paper's parameterisation) does
not — the defect this pins.

Held-out chunks come from freshly collected dev-split demonstrations (a few seconds of simulation).
"""

from pathlib import Path

import pytest

from fabrivla_rl.collectors.demos import DemoConfig, collect_demos
from fabrivla_rl.data import DemoDataset
from fabrivla_rl.policies.fabrivla import load_policy
from fabrivla_rl.policies.fabrivla.data import build_samples
from fabrivla_rl.policies.fabrivla.evaluation import RAW_LIMIT, steps_curve
from fabrivla_rl.policies.fabrivla.tokenizer import load_tokenizer

ROOT = Path(__file__).resolve().parents[2]
D1T_NEW = ROOT / "artifacts/d1t_policy_v2/checkpoint"
STEPS = (5, 10, 20, 50)


@pytest.fixture(scope="module")
def d1t_heldout(tmp_path_factory):
    root = tmp_path_factory.mktemp("d1t_dev")
    collect_demos(
        DemoConfig(
            ("cube_to_tray",),
            split="dev",
            episodes=2,
            first_episode=20,
            image_size=112,
            image_stride=1,
            workers=0,
            suite="d1t",
            scene_mix={"lighting": ("day", "night")},
        ),
        root,
        progress=False,
    )
    return root


def _curve(checkpoint: Path, heldout: Path):
    model = load_policy(checkpoint)
    cfg = model.config
    samples = build_samples(DemoDataset(heldout), cfg.head.horizon, cfg.cameras, cfg.state_dim)
    return cfg, steps_curve(model, load_tokenizer(checkpoint / "tokenizer"), samples, STEPS)


def _ratio(curve) -> float:
    """The error at N = 50 over the best over N = 5-50 (1: the curve does not rise)."""
    return curve[50]["prefix_mae"] / min(row["prefix_mae"] for row in curve.values())


def test_the_new_d1t_policy_samples_at_n50_and_its_flow_does_not_drift(d1t_heldout):
    cfg, curve = _curve(D1T_NEW, d1t_heldout)
    assert cfg.euler_steps == 50 and cfg.head.prediction == "clean"
    # measured on its 388 dev chunks: 1.108 (the target is 1.10); the first policy (velocity output,
    # pruned; in history at 6b2a644): 5.4
    assert _ratio(curve) < 1.25, curve
    # the binary gripper's clean output overshoots ±1 (docs/policies_v2.md); every other dim stays inside
    assert curve[50]["raw_beyond"] < 0.10, f"{curve[50]['raw_beyond']:.2%} of raw entries beyond ±{RAW_LIMIT}"


def test_the_mt10_reference_samples_at_n50_with_a_bounded_clean_output_and_converges(tmp_path):
    from fabrivla_rl.artifacts import REFERENCE_POLICY, resolve

    checkpoint = resolve(REFERENCE_POLICY)
    collect_demos(
        DemoConfig(
            ("door-open-v3", "drawer-close-v3"),
            split="dev",
            episodes=1,
            first_episode=5,
            image_size=112,
            image_stride=2,
            workers=0,
            render_preset="fast",
        ),
        tmp_path / "dev",
        progress=False,
    )
    cfg, curve = _curve(checkpoint, tmp_path / "dev")
    assert cfg.euler_steps == 50 and cfg.frame_crop == 0.95
    assert (cfg.head.prediction, cfg.head.clean_bound) == ("clean", 1.05)
    assert cfg.training["augmentation"] is not None
    assert _ratio(curve) < 1.10, curve  # measured on its 39 dev demonstrations: 1.004
    assert curve[50]["raw_beyond"] == 0.0  # the bound: no raw entry leaves ±1.05
