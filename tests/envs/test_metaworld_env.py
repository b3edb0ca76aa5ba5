import gc

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from fabrivla_rl import keys
from fabrivla_rl.envs import make_decision_env
from fabrivla_rl.envs.suites.mt50 import TASKS
from fabrivla_rl.envs.suites.mt50.env import MetaWorldEnv
from fabrivla_rl.errors import ConfigurationError, EnvError
from tests.conftest import SMALL


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_every_task_builds_resets_steps_and_passes_spec_check(task):
    env = MetaWorldEnv(task)  # default: one 224x224 camera
    try:
        check_env_specs(env, seed=0)
        td = env.rollout(3)
        assert td["next", "observation", "image", "corner2"].shape == (3, 3, 224, 224)
        assert td["next", "observation", "state"].shape == (3, 4)
        assert td["language_instruction"][0] == env.instruction
    finally:
        env.close()


def test_state_is_proprioception_and_privileged_key_is_separate():
    env = MetaWorldEnv("pick-place-v3", image_size=SMALL)
    td = env.reset()
    privileged = td[keys.PRIVILEGED_OBS_KEY]
    assert privileged.shape == (39,)
    assert torch.equal(td[keys.STATE_KEY], privileged[:4].float())
    # what a policy can read: the canonical keys. None of it is privileged.
    canonical = td.select(keys.OBSERVATION_KEY, keys.INSTRUCTION_KEY)
    leaves = set(canonical.keys(include_nested=True, leaves_only=True))
    assert leaves == {keys.STATE_KEY, (*keys.IMAGE_KEY, "corner2")}
    assert canonical[keys.INSTRUCTION_KEY] == env.instruction
    goal = privileged[-3:]
    assert goal.abs().sum() > 0  # the goal is in the privileged observation...
    state_vals = canonical[keys.STATE_KEY].double()
    assert not any(torch.isclose(state_vals, g).any() for g in goal)  # ...and not in the state


def test_frames_change_between_decisions_after_renderers_were_closed():
    # the stale-renderer bug appears after renderers are created and closed in one process
    for task in ("reach-v3", "door-open-v3", "push-v3"):
        MetaWorldEnv(task, image_size=SMALL).close()
    gc.collect()
    env = make_decision_env("mt50", "reach-v3", image_size=SMALL)
    td = env.reset()
    frames = [td[keys.IMAGE_KEY]["corner2"].clone()]
    for _ in range(4):
        td["action"] = torch.tensor([[1.0, 1.0, -1.0, 1.0]]).expand(5, 4)
        td = env.step(td)["next"]
        frames.append(td[keys.IMAGE_KEY]["corner2"].clone())
    for a, b in zip(frames, frames[1:]):
        assert not torch.equal(a, b), "consecutive decision frames are identical (stale renderer)"
    other = MetaWorldEnv("door-open-v3", image_size=SMALL).reset()[keys.IMAGE_KEY]["corner2"]
    assert not torch.equal(other, frames[0])


def test_multiple_cameras_and_sizes():
    env = MetaWorldEnv("reach-v3", cameras=("corner", "topview"), image_size=(48, 80))
    td = env.reset()
    assert td[keys.IMAGE_KEY]["corner"].shape == (3, 48, 80)
    assert td[keys.IMAGE_KEY]["topview"].dtype == torch.uint8
    assert not torch.equal(td[keys.IMAGE_KEY]["corner"], td[keys.IMAGE_KEY]["topview"])
    with pytest.raises(ConfigurationError, match="unknown camera"):
        MetaWorldEnv("reach-v3", cameras=("top",))


def test_actions_are_clipped_and_bad_actions_rejected():
    env = MetaWorldEnv("reach-v3", cameras=())
    td = env.reset()
    td["action"] = torch.tensor([2.0, -3.0, 0.5, 1.5])
    out = env.step(td)["next"]
    assert torch.equal(out[keys.EXECUTED_ACTION_KEY], torch.tensor([1.0, -1.0, 0.5, 1.0]))
    td = out
    td["action"] = torch.tensor([float("nan"), 0.0, 0.0, 0.0])
    with pytest.raises(EnvError, match="non-finite"):
        env.step(td)
    with pytest.raises(ConfigurationError, match="unknown Meta-World"):
        MetaWorldEnv("reach")


def test_terminates_at_first_success_and_truncates_at_horizon():
    env = MetaWorldEnv("reach-v3", cameras=(), max_episode_steps=7)
    td = env.rollout(100)
    assert td.shape == (7,)
    assert td["next", "truncated"][-1].item() and not td["next", "truncated"][:-1].any()
    assert int(td["next", keys.STEP_COUNT_KEY][-1]) == 7
    with pytest.raises(EnvError, match="reset first"):
        env.step(td[-1]["next"].set("action", torch.zeros(4)))

    from fabrivla_rl.envs.suites.mt50.expert import ScriptedExpert

    env = MetaWorldEnv("reach-v3", cameras=())
    td = env.rollout(400, ScriptedExpert("reach-v3"), break_when_any_done=True)
    success = td["next", "success"].squeeze(-1)
    assert success[-1] and not success[:-1].any()
    assert td["next", "terminated"][-1].item()


def test_renders_only_when_asked():
    env = MetaWorldEnv("reach-v3", image_size=SMALL)
    td = env.reset()
    before = env.render_count
    td["action"] = torch.zeros(4)
    td[keys.RENDER_REQUEST_KEY] = torch.tensor(False)
    out = env.step(td)["next"]
    assert env.render_count == before and keys.IMAGE_KEY not in out.keys(include_nested=True)
    out["action"] = torch.zeros(4)
    out = env.step(out)["next"]  # no request: render (plain TorchRL use)
    assert env.render_count == before + 1
    assert out[keys.IMAGE_KEY]["corner2"].shape == (3, *SMALL)
    np.testing.assert_array_less(0, out[keys.IMAGE_KEY]["corner2"].float().std().item())


def test_freeing_one_renderer_leaves_the_others_intact():
    # mujoco.Renderer.close frees its GL context first, then deletes its textures in the
    # *current* context, i.e. another live renderer's: that one then renders blank frames
    other = MetaWorldEnv("door-open-v3", image_size=SMALL)
    other.reset()
    keep = MetaWorldEnv("reach-v3", image_size=SMALL)
    before = keep.reset(TensorDict({keys.EPISODE_SEED_KEY: 0}))[keys.IMAGE_KEY]["corner2"]
    del other  # while keep's context is the current one
    gc.collect()
    after = keep.reset(TensorDict({keys.EPISODE_SEED_KEY: 0}))[keys.IMAGE_KEY]["corner2"]
    assert torch.equal(before, after)
    assert before.float().std() > 20  # a real scene, not a blank frame
