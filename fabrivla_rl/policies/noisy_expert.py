"""A suite's scripted expert plus seeded noise, as a stand-in chunking policy."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from fabrivla_rl import keys
from fabrivla_rl.envs.suite import get_suite


class NoisyExpertPolicy(TensorDictModuleBase):
    """The scripted expert of each row's task plus seeded Gaussian noise: a stand-in chunking policy.

    Reads the privileged observation, the row's task index (``("plan", "task_index")``,
    into the suite's task table) and ``("policy_query", "noise_seed")``; writes an
    ``(n_exec, d)`` prefix (the expert's action repeated, plus N(0, noise_std²) noise from
    a generator seeded per row) and, like a learned policy, query summaries under
    ``policy_query``: the privileged observation as "context" and the state as "state",
    so that JCAC can be attached to it. Rows with task index -1 (idle) get zeros.

    Examples:
        >>> policy = NoisyExpertPolicy("mt50", n_exec=5, noise_std=0.1)
        >>> policy.fingerprint()
        'expert+noise:mt50:n_exec=5:std=0.1'
    """

    in_keys = [keys.PRIVILEGED_OBS_KEY, keys.PLAN_TASK_INDEX_KEY, keys.NOISE_SEED_KEY]
    out_keys = [keys.ACTION_KEY, keys.POLICY_CONTEXT_KEY, keys.POLICY_STATE_KEY]

    def __init__(self, suite: str, n_exec: int, noise_std: float = 0.1):
        super().__init__()
        if noise_std < 0:
            raise ValueError(f"noise_std must be >= 0, got {noise_std}")
        self.suite = suite
        self.n_exec = n_exec
        self.noise_std = float(noise_std)
        self.action_dim = get_suite(suite).embodiment.action_dim
        self._experts: dict[int, object] = {}

    def fingerprint(self) -> str:
        """The identity of this policy (what a JCAC calibration on it is valid for)."""
        return f"expert+noise:{self.suite}:n_exec={self.n_exec}:std={self.noise_std:g}"

    def _row(self, task_index: int, obs: np.ndarray, seed: int) -> torch.Tensor:
        d = self.action_dim
        if task_index < 0:
            return torch.zeros(self.n_exec, d)
        expert = self._experts.get(task_index)
        if expert is None:
            suite = get_suite(self.suite)
            expert = self._experts[task_index] = suite.make_expert(suite.tasks[task_index])
        action = torch.as_tensor(np.asarray(expert.act(obs), dtype=np.float32)).expand(self.n_exec, d)
        noise = torch.randn(self.n_exec, d, generator=torch.Generator().manual_seed(seed))
        return action + self.noise_std * noise

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(keys.PRIVILEGED_OBS_KEY)
        batch = obs.shape[:-1]
        flat_obs = obs.reshape(-1, obs.shape[-1]).detach().cpu().numpy()
        tasks = tensordict.get(keys.PLAN_TASK_INDEX_KEY).reshape(-1).tolist()
        seeds = tensordict.get(keys.NOISE_SEED_KEY).reshape(-1).tolist()
        prefix = torch.stack([self._row(t, o, s) for t, o, s in zip(tasks, flat_obs, seeds)])
        tensordict.set(keys.ACTION_KEY, prefix.reshape(*batch, self.n_exec, self.action_dim))
        tensordict.set(keys.POLICY_CONTEXT_KEY, obs.float())
        tensordict.set(keys.POLICY_STATE_KEY, tensordict.get(keys.STATE_KEY).float())
        return tensordict
