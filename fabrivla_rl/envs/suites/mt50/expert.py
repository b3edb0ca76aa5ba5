"""Meta-World's scripted policies, as the MT50 suite's expert (imports ``metaworld``).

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
from fabrivla_rl.envs.suites.mt50 import SUITE


class ScriptedExpert(TensorDictModuleBase):
    """Meta-World's hand-written policy for one task.

    Writes the expert's raw (unclipped) action under ``action``; with ``n_exec`` set it
    writes an ``(n_exec, 4)`` prefix that repeats it, for use through the chunk executor
    (``n_exec=1`` is the reactive closed-loop expert).

    Examples:
        >>> from fabrivla_rl.envs.suites.mt50.env import MetaWorldEnv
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

        self.task = SUITE.check_task(task)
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
