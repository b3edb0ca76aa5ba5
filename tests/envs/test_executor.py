import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, StepCounter, Transform, TransformedEnv
from torchrl.envs.utils import check_env_specs

from fabrivla_rl import keys
from fabrivla_rl.envs import ChunkExecutor, make_decision_env
from fabrivla_rl.envs.suites.mt50.env import MetaWorldEnv
from fabrivla_rl.errors import ConfigurationError, EnvError
from tests.conftest import SMALL


class HalveAction(Transform):
    """A control-step perturbation: the simulator receives half the policy's action."""

    def __init__(self):
        super().__init__(in_keys_inv=["action"], out_keys_inv=["action"])

    def _inv_apply_transform(self, action):
        return action * 0.5


def _prefix(n=5, scale=0.8):
    return torch.linspace(-scale, scale, n * 4).reshape(n, 4)


@pytest.mark.parametrize("n_exec", [1, 5, 10])
def test_runs_exactly_n_exec_steps_and_renders_once_per_decision(n_exec):
    env = make_decision_env("mt50", "reach-v3", n_exec=n_exec, image_size=SMALL)
    check_env_specs(env, seed=0)
    assert env.full_action_spec["action"].shape == (n_exec, 4)
    td = env.reset(TensorDict({keys.EPISODE_SEED_KEY: 1}))
    for decision in range(1, 4):
        renders = env.base_env.render_count
        td["action"] = _prefix(n_exec)
        td = env.step(td)["next"]
        assert env.base_env.render_count - renders == 1
        assert int(td[keys.STEP_COUNT_KEY]) == decision * n_exec
        assert int(td[keys.EXECUTED_STEPS_KEY]) == n_exec
        assert torch.allclose(td[keys.EXECUTOR_KEY]["executed_actions"], _prefix(n_exec))
        assert td[keys.IMAGE_KEY]["corner2"].shape == (3, *SMALL)


def test_episode_end_inside_a_prefix_stops_early():
    env = make_decision_env("mt50", "reach-v3", n_exec=5, image_size=SMALL, max_episode_steps=7)
    td = env.reset()
    td["action"] = _prefix()
    td = env.step(td)["next"]
    renders = env.base_env.render_count
    td["action"] = _prefix()
    td = env.step(td)["next"]
    assert int(td[keys.EXECUTED_STEPS_KEY]) == 2 and int(td[keys.STEP_COUNT_KEY]) == 7
    assert td["truncated"].item() and td["done"].item()
    assert env.base_env.render_count - renders == 1
    executed = td[keys.EXECUTOR_KEY]["executed_actions"]
    assert torch.allclose(executed[:2], _prefix()[:2]) and not executed[2:].any()


def test_success_inside_prefix_is_reported():
    from fabrivla_rl.envs.suites.mt50.expert import ScriptedExpert

    env = make_decision_env("mt50", "reach-v3", n_exec=1, cameras=())
    ro = env.rollout(400, ScriptedExpert("reach-v3", n_exec=1))
    assert ro["next", keys.PREFIX_SUCCESS_KEY][-1].item()
    assert ro["next", "terminated"][-1].item()


def test_control_step_transforms_act_at_every_control_step():
    base = MetaWorldEnv("reach-v3", image_size=SMALL)
    env = TransformedEnv(
        base,
        Compose(
            StepCounter(step_count_key="control_steps"),
            HalveAction(),
            ChunkExecutor(5),
            StepCounter(step_count_key="decisions"),
        ),
    )
    check_env_specs(env, seed=0)
    td = env.reset()
    for decision in (1, 2):
        renders = base.render_count
        td["action"] = _prefix()
        td = env.step(td)["next"]
        assert int(td["control_steps"]) == 5 * decision
        assert int(td["decisions"]) == decision
        assert base.render_count - renders == 1
        assert torch.allclose(td[keys.EXECUTOR_KEY]["executed_actions"], 0.5 * _prefix())


def test_lean_and_transform_paths_agree():
    lean = make_decision_env("mt50", "push-v3", cameras=())
    generic = make_decision_env("mt50", "push-v3", cameras=(), control_transforms=[StepCounter(step_count_key="n")])
    outs = []
    for env in (lean, generic):
        td = env.reset(TensorDict({keys.EPISODE_SEED_KEY: 4}))
        for _ in range(3):
            td["action"] = _prefix(scale=1.5)
            td = env.step(td)["next"]
        outs.append(td)
    assert torch.equal(outs[0][keys.PRIVILEGED_OBS_KEY], outs[1][keys.PRIVILEGED_OBS_KEY])
    assert torch.equal(outs[0][keys.EXECUTOR_KEY]["executed_actions"], outs[1][keys.EXECUTOR_KEY]["executed_actions"])


def test_bad_prefix_and_config_are_clear_errors():
    env = make_decision_env("mt50", "reach-v3", cameras=())
    td = env.reset()
    td["action"] = torch.zeros(3, 4)
    with pytest.raises(EnvError, match=r"prefixes of shape \(5, d\)"):
        env.step(td)
    td["action"] = torch.full((5, 4), float("nan"))
    with pytest.raises(EnvError, match="non-finite"):
        env.step(td)
    with pytest.raises(ConfigurationError):
        ChunkExecutor(0)


def test_decision_env_reset_uses_the_requested_seed():
    """TransformedEnv forwards only state keys to the base reset: the seed must be one."""
    env = make_decision_env("mt50", "reach-v3", n_exec=5, cameras=())
    a = env.reset(TensorDict({keys.EPISODE_SEED_KEY: 140_003}))
    b = env.reset(TensorDict({keys.EPISODE_SEED_KEY: 140_003}))
    c = env.reset(TensorDict({keys.EPISODE_SEED_KEY: 140_004}))
    assert int(a[keys.EPISODE_SEED_KEY]) == 140_003 and int(c[keys.EPISODE_SEED_KEY]) == 140_004
    assert torch.equal(a[keys.PRIVILEGED_OBS_KEY], b[keys.PRIVILEGED_OBS_KEY])
    assert not torch.equal(a[keys.PRIVILEGED_OBS_KEY], c[keys.PRIVILEGED_OBS_KEY])
    env.close()
