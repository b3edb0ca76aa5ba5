"""Each perturbation's effect, checked numerically against the simulator; stacking; seeding."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from fabrivla_rl import keys
from fabrivla_rl.envs import make_decision_env
from fabrivla_rl.envs.conditions import condition_transforms
from fabrivla_rl.envs.perturbations import (
    TRUE_STATE_KEY,
    ActionDelay,
    ActionScale,
    Brightness,
    ObjectDisplacement,
    StateNoise,
)
from fabrivla_rl.errors import ConfigurationError

SEED = 140_002
PREFIX = torch.tensor(
    [[0.5, -0.2, 0.1, -1.0], [0.1, 0.3, -0.4, 1.0], [-0.6, 0.2, 0.2, 0.5], [0.3, 0.3, 0.3, -0.5], [0.2, -0.7, 0.0, 0.0]]
)


def env(task="pick-place-v3", control=(), decision=(), **kw):
    return make_decision_env(
        "mt50",
        task,
        n_exec=5,
        control_transforms=list(control),
        decision_transforms=list(decision),
        image_size=(32, 32),
        **kw,
    )


def run(e, decisions=2, seed=SEED):
    td = e.reset(TensorDict({keys.EPISODE_SEED_KEY: seed}))
    outs = [td]
    for k in range(decisions):
        td.set(keys.ACTION_KEY, PREFIX.roll(k, 0))
        td = e.step(td)["next"]
        outs.append(td)
    return outs


@pytest.mark.parametrize("factor", [0.6, 1.8])
def test_brightness_scales_pixels_with_clipping_and_leaves_the_simulator_alone(factor):
    plain, bright = run(env()), run(env(decision=[Brightness(factor)]))
    for a, b in zip(plain, bright):
        frame = a.get(keys.IMAGE_KEY)["corner2"].float()
        assert torch.equal(b.get(keys.IMAGE_KEY)["corner2"], (frame * factor).round().clamp(0, 255).to(torch.uint8))
        assert torch.equal(a.get(keys.STATE_KEY), b.get(keys.STATE_KEY))
    if factor > 1:
        assert (bright[-1].get(keys.IMAGE_KEY)["corner2"] == 255).any()  # clipped, not wrapped


def test_delay_applies_exactly_the_previous_commanded_action_and_zero_first():
    out = run(env(control=[ActionDelay(1)], cameras=()), decisions=2)
    applied = torch.cat([out[1]["executor", "executed_actions"], out[2]["executor", "executed_actions"]])
    commanded = torch.cat([PREFIX, PREFIX.roll(1, 0)]).clamp(-1, 1)
    assert torch.equal(applied[0], torch.zeros(4))
    assert torch.equal(applied[1:], commanded[:-1])


def test_xyz_scale_scales_translation_and_keeps_the_gripper():
    out = run(env(control=[ActionScale(0.8)], cameras=()), decisions=1)
    applied = out[1]["executor", "executed_actions"]
    assert torch.allclose(applied[:, :3], (PREFIX[:, :3] * 0.8).clamp(-1, 1)) and torch.equal(
        applied[:, 3], PREFIX[:, 3]
    )


def test_state_noise_is_seeded_by_the_episode_and_keeps_the_true_state():
    plain = run(env(cameras=()), decisions=20)
    noisy, again = (
        run(env(decision=[StateNoise(0.05)], cameras=()), decisions=20),
        run(env(decision=[StateNoise(0.05)], cameras=()), decisions=20),
    )
    other = run(env(decision=[StateNoise(0.05)], cameras=()), decisions=20, seed=SEED + 1)
    noise = torch.stack([n.get(keys.STATE_KEY) - n.get(TRUE_STATE_KEY) for n in noisy])
    assert all(torch.equal(p.get(keys.STATE_KEY), n.get(TRUE_STATE_KEY)) for p, n in zip(plain, noisy))
    assert all(torch.equal(a.get(keys.STATE_KEY), b.get(keys.STATE_KEY)) for a, b in zip(noisy, again))
    other_noise = torch.stack([n.get(keys.STATE_KEY) - n.get(TRUE_STATE_KEY) for n in other])
    assert not torch.allclose(noise, other_noise)
    # 84 draws of N(0, 0.05²): the sample std lies within 25% of 0.05 with overwhelming probability
    assert 0.0375 < noise.std().item() < 0.0625 and abs(noise.mean().item()) < 0.02


@pytest.mark.parametrize("task", ["pick-place-v3", "drawer-open-v3"])  # a free object and a fixture
def test_displacement_moves_the_object_by_the_offset_at_the_chosen_step(task):
    from fabrivla_rl.envs.suites.mt50.env import MetaWorldEnv

    base = MetaWorldEnv(task, cameras=())
    base.reset(TensorDict({keys.EPISODE_SEED_KEY: SEED}))
    # Meta-World moves fixtures at reset without recomputing positions: the first step shows where they are
    base.step(TensorDict({keys.ACTION_KEY: torch.zeros(4)}))
    before, target = base._sim._get_pos_objects()[:3].copy(), base._sim._target_pos.copy()
    after = base.displace_object(0.05, -0.03)
    assert np.allclose(after - before, [0.05, -0.03, 0.0], atol=1e-9)
    moved_target = base._sim._target_pos - target
    assert np.allclose(moved_target, [0.05, -0.03, 0.0] if task == "drawer-open-v3" else 0.0)  # fixtures carry the goal
    transform = ObjectDisplacement(3, 0.05, -0.03)
    ends = []
    for control in ([], [transform]):  # the same episode, zero actions, without and with the displacement
        e = env(task, control=control, cameras=())
        td = e.reset(TensorDict({keys.EPISODE_SEED_KEY: SEED}))
        td.set(keys.ACTION_KEY, torch.zeros(5, 4))
        ends.append(e.step(td)["next"].get(keys.PRIVILEGED_OBS_KEY)[4:6].numpy())
    assert transform.displaced_at == 3
    assert np.allclose(ends[1] - ends[0], [0.05, -0.03], atol=2e-3)


def test_the_five_stack_and_each_still_holds():
    control, decision = condition_transforms(
        "displace@3:0.05:0.0+delay@1+xyz-scale@0.8+brightness@0.6+state-noise@0.05"
    )
    assert [type(t) for t in control] == [ObjectDisplacement, ActionDelay, ActionScale]
    assert [type(t) for t in decision] == [Brightness, StateNoise]
    stacked = run(env(control=control, decision=decision), decisions=1)
    applied = stacked[1]["executor", "executed_actions"]
    # delay nearest the simulator, scale outside it: the applied action is the previous commanded one, scaled
    assert torch.equal(applied[0], torch.zeros(4))
    assert torch.allclose(applied[1:, :3], PREFIX[:-1, :3] * 0.8) and torch.equal(applied[1:, 3], PREFIX[:-1, 3])
    assert control[0].displaced_at == 3
    noise = stacked[1].get(keys.STATE_KEY) - stacked[1].get(TRUE_STATE_KEY)
    assert 0 < noise.abs().max() < 0.3
    assert stacked[1].get(keys.IMAGE_KEY)["corner2"].max() <= round(255 * 0.6)


def test_condition_names_parse_and_bad_ones_are_clear_errors():
    with pytest.raises(ConfigurationError, match=r"displace@<int:float:float> needs 3"):
        condition_transforms("displace@120:0.05")
    with pytest.raises(ConfigurationError, match="twice"):
        condition_transforms("delay@1+delay@2")
    with pytest.raises(ConfigurationError, match="nominal cannot be stacked"):
        condition_transforms("nominal+delay@1")
    with pytest.raises(ConfigurationError, match="unknown condition"):
        condition_transforms("blur@2")
    with pytest.raises(ConfigurationError, match=">= 1"):
        condition_transforms("delay@0")


def test_a_grasped_object_is_still_the_one_displaced():
    """Which joint moves is found on the freshly reset scene: in the hand, the peg is not the nearest body to itself."""
    from fabrivla_rl.envs.suites.mt50.env import MetaWorldEnv, displacement_mode
    from fabrivla_rl.envs.suites.mt50.expert import ScriptedExpert

    env, expert = MetaWorldEnv("peg-insert-side-v3", cameras=()), ScriptedExpert("peg-insert-side-v3")
    td = env.reset(TensorDict({keys.EPISODE_SEED_KEY: SEED}))
    for _ in range(70):  # the expert has picked the peg up by now
        td = env.step(
            TensorDict({keys.ACTION_KEY: torch.from_numpy(expert.act(td.get(keys.PRIVILEGED_OBS_KEY).numpy()))})
        )["next"]
    before = env._sim._get_pos_objects()[:3].copy()
    assert before[2] > 0.05 and displacement_mode(env._sim, env.task) is None  # lifted: the heuristic alone fails
    assert np.allclose(env.displace_object(0.05, 0.0) - before, [0.05, 0.0, 0.0], atol=1e-9)
