"""Meta-World's scripted policies as TensorDict policies.

They read the privileged simulator observation, which learned policies never see,
and act at every control step (reactive, H_e = 1).
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from fabrivla_rl import keys
from fabrivla_rl.envs.mt50 import check_task


class ScriptedExpert(TensorDictModuleBase):
    """Meta-World's hand-written policy for one task.

    Writes the expert's raw (unclipped) action under ``action``; with ``n_exec`` set it
    writes an ``(n_exec, 4)`` prefix that repeats it, for use through the chunk executor
    (``n_exec=1`` is the reactive closed-loop expert).

    Examples:
        >>> from fabrivla_rl.envs import MetaWorldEnv
        >>> env = MetaWorldEnv("reach-v3", cameras=())
        >>> td = env.rollout(400, ScriptedExpert("reach-v3"))
        >>> bool(td["next", "success"].any())
        True
    """

    in_keys = [keys.PRIVILEGED_OBS_KEY]
    out_keys = [keys.ACTION_KEY]

    def __init__(self, task: str, n_exec: int | None = None):
        super().__init__()
        from metaworld.policies import ENV_POLICY_MAP

        self.task = check_task(task)
        self.n_exec = n_exec
        self._policy = ENV_POLICY_MAP[self.task]()

    def act(self, privileged_obs: np.ndarray) -> np.ndarray:
        """The raw expert action for one 39-dim observation."""
        with warnings.catch_warnings():  # "Constant(s) may be too high": the env clips
            warnings.simplefilter("ignore", UserWarning)
            return np.asarray(self._policy.get_action(privileged_obs), dtype=np.float32)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(keys.PRIVILEGED_OBS_KEY, None)
        if obs is None:
            raise KeyError(f"ScriptedExpert reads {keys.PRIVILEGED_OBS_KEY}, which this tensordict lacks")
        obs = obs.detach().cpu().numpy()
        flat = obs.reshape(-1, obs.shape[-1])
        action = torch.from_numpy(np.stack([self.act(o) for o in flat])).reshape(*obs.shape[:-1], -1)
        if self.n_exec is not None:
            action = action.unsqueeze(-2).expand(*action.shape[:-1], self.n_exec, action.shape[-1]).clone()
        tensordict.set(keys.ACTION_KEY, action)
        return tensordict


class NoisyExpertPolicy(TensorDictModuleBase):
    """The scripted expert of each row's task plus seeded Gaussian noise: a stand-in chunking policy.

    Reads the privileged observation, the row's task index (``("plan", "task_index")``,
    written by the plan env) and ``("policy_query", "noise_seed")``; writes an
    ``(n_exec, 4)`` prefix (the expert's action repeated, plus N(0, noise_std²) noise from
    a generator seeded per row) and, like a learned policy, query summaries under
    ``policy_query``: the privileged observation as "context" and the state as "state",
    so that JCAC can be attached to it. Rows with task index -1 (idle) get zeros.
    """

    in_keys = [keys.PRIVILEGED_OBS_KEY, ("plan", "task_index"), keys.NOISE_SEED_KEY]
    out_keys = [keys.ACTION_KEY, keys.POLICY_CONTEXT_KEY, keys.POLICY_STATE_KEY]

    def __init__(self, n_exec: int, noise_std: float = 0.1):
        super().__init__()
        if noise_std < 0:
            raise ValueError(f"noise_std must be >= 0, got {noise_std}")
        self.n_exec = n_exec
        self.noise_std = float(noise_std)
        self._experts: dict[int, ScriptedExpert] = {}

    def _row(self, task_index: int, obs: np.ndarray, seed: int) -> torch.Tensor:
        if task_index < 0:
            return torch.zeros(self.n_exec, 4)
        from fabrivla_rl.envs.mt50 import TASKS

        expert = self._experts.get(task_index)
        if expert is None:
            expert = self._experts[task_index] = ScriptedExpert(TASKS[task_index])
        action = torch.from_numpy(expert.act(obs)).expand(self.n_exec, 4)
        noise = torch.randn(self.n_exec, 4, generator=torch.Generator().manual_seed(seed))
        return action + self.noise_std * noise

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(keys.PRIVILEGED_OBS_KEY)
        batch = obs.shape[:-1]
        flat_obs = obs.reshape(-1, obs.shape[-1]).detach().cpu().numpy()
        tasks = tensordict.get(("plan", "task_index")).reshape(-1).tolist()
        seeds = tensordict.get(keys.NOISE_SEED_KEY).reshape(-1).tolist()
        prefix = torch.stack([self._row(t, o, s) for t, o, s in zip(tasks, flat_obs, seeds)])
        tensordict.set(keys.ACTION_KEY, prefix.reshape(*batch, self.n_exec, 4))
        tensordict.set(keys.POLICY_CONTEXT_KEY, obs.float())
        tensordict.set(keys.POLICY_STATE_KEY, tensordict.get(keys.STATE_KEY).float())
        return tensordict
