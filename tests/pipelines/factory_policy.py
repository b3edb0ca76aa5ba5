"""A policy defined outside the library, named on the command line as ``tests.pipelines.factory_policy:tinyvla``.

TorchRL's ``TinyVLA`` (untrained, seeded) behind the adapter, for the toy suite's one camera at
28² frames: what a user's own policy module looks like.
"""

import torch
from torchrl.modules import TinyVLA

from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.policies.tinyvla import TinyVLAPolicy, loaded_tinyvla
from tests.toy_suite import REFERENCE


def tinyvla(*, suite=None, n_exec=None, noise_std=None, cameras=None):
    if suite not in (None, REFERENCE):
        raise ConfigurationError(f"this TinyVLA drives the toy suite, not {suite}")
    if noise_std is not None or cameras not in (None, ("top",)):
        raise ConfigurationError("this TinyVLA takes no noise and sees the 'top' camera only")
    torch.manual_seed(0)
    vla = TinyVLA(action_dim=2, chunk_size=6, hidden_dim=24)
    policy = TinyVLAPolicy(vla, camera="top", n_exec=n_exec or 4, image_size=28, state_dim=2)
    return loaded_tinyvla(policy, REFERENCE, label="TinyVLA (a factory outside the library)")
