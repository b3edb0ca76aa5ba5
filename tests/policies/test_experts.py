import pytest
from tensordict import TensorDict

from fabrivla_rl import keys
from fabrivla_rl.envs.seeds import SPLITS
from fabrivla_rl.envs.suites.mt50.env import MetaWorldEnv
from fabrivla_rl.envs.suites.mt50.expert import ScriptedExpert

EASY_SAMPLE = ["reach-v3", "button-press-v3", "drawer-open-v3", "door-open-v3", "window-close-v3"]


@pytest.mark.parametrize("task", EASY_SAMPLE)
def test_expert_succeeds_on_easy_tasks(task):
    env = MetaWorldEnv(task, cameras=())
    expert = ScriptedExpert(task)
    for i in range(2):
        start = env.reset(TensorDict({keys.EPISODE_SEED_KEY: SPLITS["eval"].seed(i)}))
        td = env.rollout(400, expert, auto_reset=False, tensordict=start)
        assert td["next", "success"].any(), f"{task} seed {i}"


def test_expert_reads_only_the_privileged_key():
    expert = ScriptedExpert("reach-v3", n_exec=3)
    assert expert.in_keys == [keys.PRIVILEGED_OBS_KEY]
    td = MetaWorldEnv("reach-v3", cameras=()).reset()
    out = expert(td.select(keys.PRIVILEGED_OBS_KEY))
    assert out["action"].shape == (3, 4)
    assert (out["action"][0] == out["action"][2]).all()
    with pytest.raises(KeyError):
        expert(td.exclude(keys.PRIVILEGED_KEY))
