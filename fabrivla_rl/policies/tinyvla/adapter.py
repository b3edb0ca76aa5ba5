"""TorchRL's ``TinyVLA`` as a second policy class for JCAC: a thin adapter, no JCAC change.

JCAC reads three things of a query: the executed prefix (``action``, ``(H_e, d)``), a
context vector (``("policy_query", "context")``) and a state (``("policy_query", "state")``).
FabriVLA writes them itself. ``TinyVLA`` (``torchrl.modules.TinyVLA``: one ``[B, C, H, W]``
image, a hashed instruction, the proprioceptive state, a fused MLP trunk) has no context
output, so the adapter takes the **fused trunk feature** (the trunk's output, width
``hidden_dim``, read by a forward hook) as the context, and the **proprioceptive state it
was given** (raw, in env units) as the state. The first H_e actions of its chunk are the prefix.

Several cameras are stacked along the channels (TinyVLA's first convolution is lazy, so it
takes ``3·V`` channels); frames of another size are resized to the policy's ``image_size``.
A trained TinyVLA (:mod:`~fabrivla_rl.policies.tinyvla.train`) predicts in normalised units:
the adapter maps the state in and the chunk out with the normalisers it was trained with.

TinyVLA is deterministic; FabriVLA samples its chunk from noise. So that several rollouts of
one configuration differ (the studies compare them), ``action_noise_std`` adds Gaussian noise
(env units) to the executed prefix, drawn from a generator seeded by the decision's noise seed
(``("policy_query", "noise_seed")``, as the scripted expert's): a query stays reproducible.
"""

from __future__ import annotations

import hashlib

import torch
import torch.nn.functional as F
from tensordict import NonTensorStack, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from fabrivla_rl import keys
from fabrivla_rl.errors import ConfigurationError


def stacked_frames(frames: torch.Tensor, image_size: int) -> torch.Tensor:
    """``(B, V, 3, h, w)`` uint8 -> ``(B, 3·V, s, s)`` float in [0, 1]: what the TinyVLA reads."""
    b, v = frames.shape[:2]
    x = frames.flatten(0, 1).float().div_(255.0)
    if x.shape[-2:] != (image_size, image_size):
        x = F.interpolate(x, size=(image_size, image_size), mode="bilinear", antialias=True, align_corners=False)
    return x.reshape(b, v * 3, image_size, image_size)


class TinyVLAPolicy(TensorDictModuleBase):
    """A ``TinyVLA`` that reads the canonical keys of its cameras and writes what JCAC reads.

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

    def __init__(
        self,
        vla,
        *,
        camera: str | tuple[str, ...],
        n_exec: int,
        image_size: int,
        state_dim: int,
        state_normalizer=None,
        action_normalizer=None,
        action_noise_std: float = 0.0,
    ):
        super().__init__()
        chunk = vla.chunk_size if hasattr(vla, "chunk_size") else None
        if chunk is not None and not 1 <= n_exec <= chunk:
            raise ConfigurationError(f"H_e must be in 1..{chunk} (the TinyVLA chunk), got {n_exec}")
        self.vla, self.n_exec, self.image_size = vla.eval(), int(n_exec), int(image_size)
        self.cameras = (camera,) if isinstance(camera, str) else tuple(camera)
        self.state_normalizer, self.action_normalizer = state_normalizer, action_normalizer
        if not action_noise_std >= 0:
            raise ConfigurationError(f"action_noise_std must be >= 0, got {action_noise_std}")
        self.action_noise_std = float(action_noise_std)
        self._trunk: list[torch.Tensor] = []
        vla.trunk.register_forward_hook(lambda module, args, output: self._trunk.append(output))
        with torch.no_grad():  # materialise the lazy layers, so the weights exist before any fingerprint
            empty = torch.zeros(1, len(self.cameras), 3, image_size, image_size, dtype=torch.uint8)
            self.chunk(stacked_frames(empty, self.image_size), torch.zeros(1, state_dim), ["init"])

    @property
    def camera(self) -> str:
        return self.cameras[0]

    def chunk(self, images: torch.Tensor, state: torch.Tensor, instructions: list[str]) -> tuple:
        """``(chunk, trunk feature)`` for stacked images and raw states: the chunk in env units."""
        state = state.float()
        if self.state_normalizer is not None:
            state = self.state_normalizer.normalize(state)
        td = TensorDict(
            {
                keys.OBSERVATION_KEY: {"image": images, "state": state},
                keys.INSTRUCTION_KEY: NonTensorStack(*instructions),
            },
            batch_size=[len(images)],
        )
        self._trunk.clear()
        chunk = self.vla(td).get(("vla_action", "chunk"))
        if self.action_normalizer is not None:
            chunk = self.action_normalizer.denormalize(chunk)
        return chunk, self._trunk[-1]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        single = tensordict.batch_dims == 0
        td = tensordict.unsqueeze(0) if single else tensordict
        views = []
        for camera in self.cameras:
            images = td.get((*keys.IMAGE_KEY, camera), None)
            if images is None:
                raise ConfigurationError(f"TinyVLAPolicy reads camera '{camera}', which this observation lacks")
            views.append(images)
        state = td.get(keys.STATE_KEY)
        instructions = td.get(keys.INSTRUCTION_KEY)
        instructions = [instructions] if isinstance(instructions, str) else list(instructions)
        with torch.no_grad():
            chunk, context = self.chunk(stacked_frames(torch.stack(views, 1), self.image_size), state, instructions)
        prefix = chunk[:, : self.n_exec]
        if self.action_noise_std > 0:
            prefix = prefix + self.action_noise_std * self._noise(td, prefix.shape)
        out = {
            keys.ACTION_KEY: prefix,
            keys.POLICY_CONTEXT_KEY: context,
            keys.POLICY_STATE_KEY: state.float(),
        }
        for key, value in out.items():
            tensordict.set(key, value[0] if single else value)
        return tensordict

    def _noise(self, td: TensorDictBase, shape: torch.Size) -> torch.Tensor:
        seeds = td.get(keys.NOISE_SEED_KEY, None)
        if seeds is None:
            raise ConfigurationError(
                f"a TinyVLA with action noise reads each decision's noise seed ({keys.NOISE_SEED_KEY}); "
                "this observation has none"
            )
        rows = [torch.randn(shape[1:], generator=torch.Generator().manual_seed(int(s))) for s in seeds.reshape(-1)]
        return torch.stack(rows)

    def fingerprint(self) -> str:
        """Identity of the policy as queried (weights, normalisers, H_e, cameras, size), for JCAC's check."""
        h = hashlib.sha256(f"{self.camera}:{self.n_exec}".encode())
        if self.cameras != (self.camera,) or self.state_normalizer is not None:
            h.update(f"{self.cameras}:{self.image_size}".encode())
        if self.action_noise_std > 0:
            h.update(f"noise={self.action_noise_std!r}".encode())
        tensors = dict(self.vla.state_dict())
        for name, norm in (("state_norm", self.state_normalizer), ("action_norm", self.action_normalizer)):
            tensors |= {f"{name}.{k}": v for k, v in (norm.state_dict() if norm is not None else {}).items()}
        for name, tensor in sorted(tensors.items()):
            h.update(name.encode())
            h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
        return f"tinyvla:{h.hexdigest()[:16]}:n_exec={self.n_exec}"


__all__ = ["TinyVLAPolicy", "stacked_frames"]
