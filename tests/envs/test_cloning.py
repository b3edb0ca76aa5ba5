"""Simulator cloning: transparent to the policy's episode, and equal to handing the episode to the expert."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from fabrivla_rl import keys
from fabrivla_rl.collectors import build_plan
from fabrivla_rl.collectors.claims import FileClaimBoard
from fabrivla_rl.collectors.plan_env import PlanEnv
from fabrivla_rl.envs import make_decision_env
from fabrivla_rl.envs.cloning import cloned, reference_selected
from fabrivla_rl.envs.conditions import condition_transforms
from fabrivla_rl.envs.suites.mt50 import SUITE
from fabrivla_rl.envs.suites.mt50.env import MetaWorldEnv
from fabrivla_rl.errors import ConfigurationError

#: every kind of transform state at once: a delay buffer, a displacement inside a look-ahead
#: (decision 1 runs control steps 5..9), a noise generator
STATEFUL = "delay@1+displace@7:0.05:0.0+state-noise@0.05"


def _plan_env_episode(tmp_path, task, fraction, condition=STATEFUL, decisions=12):
    plan = build_plan("mt50", [task], 1, conditions=[condition])
    board = FileClaimBoard(tmp_path / f"claims-{fraction}")
    board.reset([0])
    env = PlanEnv(list(plan), board, n_exec=5, env_kwargs={"image_size": (32, 32)}, reference_fraction=fraction)
    g = torch.Generator().manual_seed(0)
    td = env.reset()
    outputs = [td.clone()]
    for _ in range(decisions):
        td["action"] = torch.rand(5, 4, generator=g) * 2 - 1
        td = env.step(td)["next"]
        outputs.append(td.clone())
        if td["done"].item():
            break
    env.close()
    return outputs


@pytest.mark.parametrize("task", ["pick-place-v3", "drawer-open-v3"])  # a free object; a fixture the displacement moves
def test_cloning_leaves_the_episode_unchanged_bit_for_bit(tmp_path, task):
    plain = _plan_env_episode(tmp_path, task, 0.0)
    cloning = _plan_env_episode(tmp_path, task, 1.0)
    assert len(plain) == len(cloning) == 13
    for a, b in zip(plain, cloning):
        b = b.exclude(keys.REFERENCE_KEY)
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in a.keys(True, True):  # frames, states, privileged observation, rewards, flags
            x, y = a.get(key), b.get(key)
            if isinstance(x, torch.Tensor):
                assert torch.equal(x, y), key
    references = torch.stack([o.get(keys.REFERENCE_KEY) for o in cloning[1:]])
    assert torch.isfinite(references).all() and references.abs().max() <= 1  # clipped commands, every decision


def test_cloning_restores_every_mt50_task(tmp_path):
    """Meta-World's Python-side state differs by task (caches, views of MuJoCo memory): all 50 restore."""
    changed = []
    for task in SUITE.tasks:
        runs = []
        for clone in (False, True):
            env = MetaWorldEnv(task, cameras=())
            env.reset(TensorDict({keys.EPISODE_SEED_KEY: 3}))
            g, h = np.random.default_rng(0), np.random.default_rng(1)
            trace = []
            for t in range(30):
                if clone and t % 5 == 0:
                    state = env.snapshot_state()
                    for _ in range(5):
                        if env.control_step(h.uniform(-1, 1, 4))[0]:
                            break
                    env.restore_state(state)
                done, _ = env.control_step(g.uniform(-1, 1, 4))
                trace.append(env._ep.last)
                if done:
                    break
            runs.append(trace)
            env.close()
        a, b = runs
        if len(a) != len(b) or any(not (np.array_equal(x[0], y[0]) and x[2:] == y[2:]) for x, y in zip(a, b)):
            changed.append(task)
    assert changed == []


def test_the_reference_is_what_the_expert_does_when_handed_the_episode(tmp_path):
    """Replay the policy's commands to decision k in a fresh env, let the expert act: its commands are A*_k."""
    task, condition = "pick-place-v3", "delay@1+displace@12:0.05:0.0"  # decision 2 displaces inside its look-ahead
    episode = _plan_env_episode(tmp_path, task, 1.0, condition=condition, decisions=6)
    g = torch.Generator().manual_seed(0)
    prefixes = [torch.rand(5, 4, generator=g) * 2 - 1 for _ in range(6)]  # what _plan_env_episode commanded
    expert = SUITE.make_expert(task)
    seed = build_plan("mt50", [task], 1)[0].seed
    for k in (0, 2, 5):
        control, decision = condition_transforms(condition)
        env = make_decision_env(
            "mt50", task, n_exec=1, control_transforms=control, decision_transforms=decision, cameras=()
        )  # one control step per call: another path through the transforms
        td = env.reset(TensorDict({keys.EPISODE_SEED_KEY: seed}))
        for prefix in prefixes[:k]:
            for action in prefix:
                td["action"] = action[None]
                td = env.step(td)["next"]
        handed = []
        for _ in range(5):
            action = expert(td.select(keys.PRIVILEGED_OBS_KEY).clone())["action"]
            handed.append(action.clamp(-1, 1))
            td["action"] = action[None]
            td = env.step(td)["next"]
        env.close()
        assert torch.equal(torch.stack(handed), episode[k + 1].get(keys.REFERENCE_KEY)), k


def test_a_stack_that_cannot_be_cloned_is_refused(tmp_path):
    from torchrl.envs import RewardScaling

    env = make_decision_env("mt50", "reach-v3", n_exec=5, cameras=(), decision_transforms=[RewardScaling(0.0, 2.0)])
    with pytest.raises(ConfigurationError, match="RewardScaling cannot be cloned"):
        with cloned(env):
            pass
    env.close()


def test_the_reference_subset_is_seeded_and_has_the_asked_share():
    picks = [reference_selected(seed, d, 0.3) for seed in range(50) for d in range(40)]
    assert picks == [reference_selected(seed, d, 0.3) for seed in range(50) for d in range(40)]
    p = np.mean(picks)
    assert abs(p - 0.3) < 4 * np.sqrt(0.3 * 0.7 / len(picks))  # binomial, 4 sd
    assert reference_selected(1, 2, 1.0) and not reference_selected(1, 2, 0.0)
