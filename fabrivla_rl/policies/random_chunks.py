"""Uniformly random action prefixes, seeded per decision: a policy for suites without a scripted expert.

TorchRL's ``RandomPolicy`` samples from the global generator, so its episodes depend on
which worker ran what; this one draws each row's prefix from ``("policy_query",
"noise_seed")``, so a run's buffers are the same on every backend and worker count.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from fabrivla_rl import keys
from fabrivla_rl.envs.suite import get_suite


class RandomChunkPolicy(TensorDictModuleBase):
    """``(n_exec, d)`` prefixes uniform in [-1, 1], one generator per row seeded by its noise seed.

    Writes the state as JCAC's query summaries (``policy_query`` context and state), like the
    noisy expert, so that a scale head can be attached. Idle rows (task index -1) get zeros.

    Examples:
        >>> policy = RandomChunkPolicy("maniskill", n_exec=5)
        >>> policy.fingerprint()
        'random:maniskill:n_exec=5'
    """

    in_keys = [keys.STATE_KEY, keys.PLAN_TASK_INDEX_KEY, keys.NOISE_SEED_KEY]
    out_keys = [keys.ACTION_KEY, keys.POLICY_CONTEXT_KEY, keys.POLICY_STATE_KEY]

    def __init__(self, suite: str, n_exec: int):
        super().__init__()
        self.suite, self.n_exec = suite, int(n_exec)
        self.action_dim = get_suite(suite).embodiment.action_dim

    def fingerprint(self) -> str:
        return f"random:{self.suite}:n_exec={self.n_exec}"

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(keys.STATE_KEY)
        batch = state.shape[:-1]
        tasks = tensordict.get(keys.PLAN_TASK_INDEX_KEY).reshape(-1).tolist()
        seeds = tensordict.get(keys.NOISE_SEED_KEY).reshape(-1).tolist()
        shape = (self.n_exec, self.action_dim)
        rows = [
            torch.zeros(shape) if task < 0 else torch.rand(shape, generator=torch.Generator().manual_seed(seed)) * 2 - 1
            for task, seed in zip(tasks, seeds)
        ]
        tensordict.set(keys.ACTION_KEY, torch.stack(rows).reshape(*batch, *shape))
        tensordict.set(keys.POLICY_CONTEXT_KEY, state.float())
        tensordict.set(keys.POLICY_STATE_KEY, state.float())
        return tensordict
