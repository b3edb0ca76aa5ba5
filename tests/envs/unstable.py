"""A test-only condition that makes the simulation diverge: NaN velocities at control step k.

``tests.envs.unstable:nan_at@K`` (a ``package.module:factory`` condition), on any MuJoCo suite.
"""

import numpy as np
from torchrl.envs import Transform

from fabrivla_rl import keys
from fabrivla_rl.envs.cloning import Stateless


def _mjdata(base):
    """The suite env's ``mujoco.MjData`` (each suite keeps it under its own name)."""
    for get in (lambda b: b.data, lambda b: b._sim.data._data, lambda b: b._sim.data):
        try:
            data = get(base)
        except AttributeError:
            continue
        if hasattr(data, "qvel"):
            return data
    raise AttributeError(f"{type(base).__name__}: no MuJoCo data found")


class NaNVelocities(Stateless, Transform):
    def __init__(self, at_step: int):
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[keys.ACTION_KEY], out_keys_inv=[keys.ACTION_KEY])
        self.at_step, self._t = at_step, 0

    def _inv_call(self, tensordict):
        if self._t == self.at_step:
            _mjdata(self.parent.base_env).qvel[:] = np.nan
        self._t += 1
        return tensordict

    def _reset(self, tensordict, tensordict_reset):
        self._t = 0
        return tensordict_reset


def nan_at(argument):
    return [NaNVelocities(int(argument))], []
