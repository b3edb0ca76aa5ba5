"""TorchRL's ``TinyVLA`` as a second policy class for JCAC: a thin adapter, no JCAC change.

JCAC reads three things of a query: the executed prefix (``action``, ``(H_e, d)``), a
context vector (``("policy_query", "context")``) and a state (``("policy_query", "state")``).
FabriVLA writes them itself. ``TinyVLA`` (``torchrl.modules.TinyVLA``: one ``[B, C, H, W]``
image, a hashed instruction, the proprioceptive state, a fused MLP trunk) has no context
output, so the adapter takes the **fused trunk feature** (the trunk's output, width
``hidden_dim``, read by a forward hook) as the context, and the **proprioceptive state it
was given** (raw, unnormalised: TinyVLA has no normaliser) as the state. The first H_e
actions of its chunk are the prefix.
"""

from __future__ import annotations

import hashlib

import torch
from tensordict import NonTensorStack, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from fabrivla_rl import keys
from fabrivla_rl.errors import ConfigurationError


class TinyVLAPolicy(TensorDictModuleBase):
    """A ``TinyVLA`` that reads the canonical keys of one camera and writes what JCAC reads.

    Examples:
        >>> from torchrl.modules import TinyVLA
        >>> policy = TinyVLAPolicy(TinyVLA(action_dim=4, chunk_size=8, hidden_dim=32), camera="corner2",
        ...                        n_exec=5, image_size=32, state_dim=4)
        >>> out = policy(observation_td)           # batched or one observation
        >>> out["action"].shape[-2:], out["policy_query", "context"].shape[-1]
        (torch.Size([5, 4]), 32)
    """

    in_keys = [keys.IMAGE_KEY, keys.STATE_KEY, keys.INSTRUCTION_KEY]
    out_keys = [keys.ACTION_KEY, keys.POLICY_CONTEXT_KEY, keys.POLICY_STATE_KEY]

    def __init__(self, vla, *, camera: str, n_exec: int, image_size: int, state_dim: int):
        super().__init__()
        chunk = vla.chunk_size if hasattr(vla, "chunk_size") else None
        if chunk is not None and not 1 <= n_exec <= chunk:
            raise ConfigurationError(f"H_e must be in 1..{chunk} (the TinyVLA chunk), got {n_exec}")
        self.vla, self.camera, self.n_exec = vla.eval(), camera, int(n_exec)
        self._trunk: list[torch.Tensor] = []
        vla.trunk.register_forward_hook(lambda module, args, output: self._trunk.append(output))
        with torch.no_grad():  # materialise the lazy layers, so the weights exist before any fingerprint
            self._query(
                torch.zeros(1, 3, image_size, image_size, dtype=torch.uint8), torch.zeros(1, state_dim), ["init"]
            )

    def _query(self, images: torch.Tensor, state: torch.Tensor, instructions: list[str]) -> tuple:
        td = TensorDict(
            {
                keys.OBSERVATION_KEY: {"image": images, "state": state.float()},
                keys.INSTRUCTION_KEY: NonTensorStack(*instructions),
            },
            batch_size=[len(images)],
        )
        self._trunk.clear()
        chunk = self.vla(td).get(("vla_action", "chunk"))
        return chunk, self._trunk[-1]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        single = tensordict.batch_dims == 0
        td = tensordict.unsqueeze(0) if single else tensordict
        images = td.get((*keys.IMAGE_KEY, self.camera), None)
        if images is None:
            raise ConfigurationError(f"TinyVLAPolicy reads camera '{self.camera}', which this observation lacks")
        state = td.get(keys.STATE_KEY)
        instructions = td.get(keys.INSTRUCTION_KEY)
        instructions = [instructions] if isinstance(instructions, str) else list(instructions)
        with torch.no_grad():
            chunk, context = self._query(images, state, instructions)
        out = {
            keys.ACTION_KEY: chunk[:, : self.n_exec],
            keys.POLICY_CONTEXT_KEY: context,
            keys.POLICY_STATE_KEY: state.float(),
        }
        for key, value in out.items():
            tensordict.set(key, value[0] if single else value)
        return tensordict

    def fingerprint(self) -> str:
        """Identity of the policy as queried (weights + H_e + camera), for JCAC's policy check."""
        h = hashlib.sha256(f"{self.camera}:{self.n_exec}".encode())
        for name, tensor in sorted(self.vla.state_dict().items()):
            h.update(name.encode())
            h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
        return f"tinyvla:{h.hexdigest()[:16]}:n_exec={self.n_exec}"


def loaded_tinyvla(policy: TinyVLAPolicy, suite: str, label: str = "TinyVLA"):
    """A :class:`~fabrivla_rl.policies.loading.LoadedPolicy` of the adapter (what collectors and builders take)."""
    from fabrivla_rl.policies.loading import LoadedPolicy

    return LoadedPolicy(policy, label, suite, policy.n_exec, (policy.camera,), 0.005, policy.fingerprint())


__all__ = ["TinyVLAPolicy", "loaded_tinyvla"]
