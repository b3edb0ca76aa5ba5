"""The seeded random policy: uniform prefixes in the action box, a function of the row's noise seed alone."""

import torch
from tensordict import TensorDict

from fabrivla_rl import keys
from fabrivla_rl.policies import RandomChunkPolicy
from fabrivla_rl.policies.loading import load_collection_policy


def rows(seeds, tasks):
    n = len(seeds)
    return TensorDict(
        {
            keys.STATE_KEY: torch.zeros(n, 8),
            keys.PLAN_TASK_INDEX_KEY: torch.tensor(tasks),
            keys.NOISE_SEED_KEY: torch.tensor(seeds),
        },
        batch_size=[n],
    )


def test_prefixes_are_uniform_in_the_box_and_fixed_by_the_seed_whatever_the_batch():
    policy = RandomChunkPolicy("maniskill", n_exec=5)
    batch = policy(rows([3, 4, 5], [0, -1, 2]))[keys.ACTION_KEY]
    assert batch.shape == (3, 5, 7) and torch.equal(batch[1], torch.zeros(5, 7))  # idle rows stay still
    alone = policy(rows([5], [2]))[keys.ACTION_KEY][0]
    assert torch.equal(batch[2], alone) and not torch.equal(batch[0], batch[2])
    many = policy(rows(list(range(400)), [0] * 400))[keys.ACTION_KEY]
    assert many.min() >= -1 and many.max() <= 1
    assert abs(float(many.mean())) < 0.02 and abs(float(many.var()) - 1 / 3) < 0.02  # U(-1, 1): mean 0, variance 1/3
    loaded = load_collection_policy("random", suite="maniskill")
    assert loaded.fingerprint == "random:maniskill:n_exec=5" and loaded.cameras == ("base_camera",)
