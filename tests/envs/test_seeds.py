import itertools

import numpy as np
import pytest
from tensordict import TensorDict

from fabrivla_rl import keys
from fabrivla_rl.envs.seeds import SPLITS, layout_rng, split_of, split_range
from fabrivla_rl.envs.suites.mt50.env import MetaWorldEnv
from fabrivla_rl.errors import ConfigurationError

LAYOUT_TASKS = ["pick-place-v3", "door-open-v3", "stick-pull-v3", "assembly-v3"]


def test_split_ranges_are_disjoint_and_named():
    for a, b in itertools.combinations(SPLITS.values(), 2):
        assert a.stop <= b.start or b.stop <= a.start, (a, b)
    assert set(SPLITS) == {"train", "dev", "scale_fit", "calibration", "test", "eval"}
    assert split_range("scale-fit") is SPLITS["scale_fit"]
    assert split_of(SPLITS["test"].seed(3)) == "test"
    with pytest.raises(ConfigurationError):
        split_range("validation")
    with pytest.raises(ConfigurationError):
        SPLITS["dev"].seed(len(SPLITS["dev"]))


def test_layout_rng_depends_on_task_and_seed_only():
    a = layout_rng("reach-v3", 5).random(3)
    assert np.array_equal(a, layout_rng("reach-v3", 5).random(3))
    assert not np.array_equal(a, layout_rng("reach-v3", 6).random(3))
    assert not np.array_equal(a, layout_rng("push-v3", 5).random(3))


def _reset_obs(env, seed):
    return env.reset(TensorDict({keys.EPISODE_SEED_KEY: seed}))[keys.PRIVILEGED_OBS_KEY].numpy()


@pytest.mark.parametrize("task", LAYOUT_TASKS)
def test_reused_env_reproduces_fresh_layout(task):
    used = MetaWorldEnv(task, cameras=())
    for seed in (11, 12, 13, 14, 15):  # many resets and some steps, consuming RNG state
        used.reset(TensorDict({keys.EPISODE_SEED_KEY: seed}))
        used.rand_step()
    fresh = MetaWorldEnv(task, cameras=())
    for seed in (3, 4):
        # object and goal positions (obs[4:18] and obs[36:39]) match exactly
        assert np.array_equal(_reset_obs(used, seed), _reset_obs(fresh, seed))
    assert not np.allclose(_reset_obs(fresh, 3)[36:], _reset_obs(fresh, 4)[36:]), "seeds must move the layout"


def test_seed_counter_without_explicit_seed():
    env = MetaWorldEnv("reach-v3", cameras=())
    env.set_seed(100)
    first = env.reset()
    second = env.reset()
    assert (int(first[keys.EPISODE_SEED_KEY]), int(second[keys.EPISODE_SEED_KEY])) == (100, 101)
    assert np.array_equal(first[keys.PRIVILEGED_OBS_KEY].numpy(), _reset_obs(env, 100))
