"""FabriVLA as a TensorDict policy on the canonical VLA keys.

Reads ``("observation", "image", <camera>)``, ``("observation", "state")`` and
``language_instruction``; writes ``("vla_action", "chunk")`` (``(H, D)``, env units),
``action`` (the ``(H_e, d)`` executed prefix) and, under ``policy_query``, the
mean-pooled fused context and the normalised padded state of the same single query, so
JCAC and the context diagnostic consume exactly what the head saw.

It subclasses :class:`~tensordict.nn.TensorDictModuleBase` rather than TorchRL's
``VLAWrapperBase``: the latter wraps a Hugging Face model's ``generate``-style action
decoding, while FabriVLA samples by integrating a velocity field with a per-query,
caller-seeded generator and returns the backbone summaries as well.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from fabrivla_rl import keys
from fabrivla_rl.errors import ConfigurationError, EnvError
from fabrivla_rl.policies.fabrivla.model import FabriVLA
from fabrivla_rl.policies.fabrivla.processor import PromptBuilder, preprocess_images


class FabriVLAPolicy(TensorDictModuleBase):
    """One query per decision: backbone once, N Euler steps with cached context K, V.

    Noise: if the tensordict carries ``policy_query/noise_seed`` (int64, one per row),
    each row's initial noise comes from a generator seeded with it (collectors seed it
    per episode and decision); otherwise from ``generator`` or torch's global RNG.
    ``n_exec`` overrides the executed horizon H_e of the config (1..H).

    Device: the query runs where the model is (``model.to("cuda")``): observations are
    moved there, the per-row generators are created there, and the outputs come back to
    the tensordict's device. A seed gives the same noise on every run on one device type;
    CPU and CUDA generators are different algorithms, so the noise (and the chunk) differs
    between device types.

    Examples:
        >>> model = load_policy("runs/policy_small/checkpoint")
        >>> policy = FabriVLAPolicy(model, load_tokenizer("runs/policy_small/checkpoint/tokenizer"))
        >>> td = policy(env.reset())            # one query
        >>> td["action"].shape, td["policy_query", "context"].shape
        (torch.Size([5, 4]), torch.Size([128]))
    """

    in_keys = [keys.IMAGE_KEY, keys.STATE_KEY, keys.INSTRUCTION_KEY]
    out_keys = [keys.ACTION_CHUNK_KEY, keys.ACTION_KEY, keys.POLICY_CONTEXT_KEY, keys.POLICY_STATE_KEY]

    def __init__(self, model: FabriVLA, tokenizer, generator: torch.Generator | None = None, n_exec: int | None = None):
        super().__init__()
        self.model = model.eval()
        self.config = model.config
        self.n_exec = self.config.n_exec if n_exec is None else int(n_exec)
        if not 1 <= self.n_exec <= self.config.head.horizon:
            raise ConfigurationError(f"H_e={self.n_exec} must be in 1..H={self.config.head.horizon} for this policy")
        self.prompts = PromptBuilder(tokenizer, model.backbone.tokens_per_image, model.backbone.image_token_id)
        self.generator = generator

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    def _noise(self, td: TensorDictBase, batch: int, device: torch.device) -> torch.Tensor:
        shape = (self.config.head.horizon, self.config.head.action_dim)
        seeds = td.get(keys.NOISE_SEED_KEY, None)
        if seeds is None:
            gen_device = self.generator.device if self.generator is not None else device
            return (torch.rand((batch, *shape), generator=self.generator, device=gen_device) * 2 - 1).to(device)
        rows = []
        for seed in seeds.reshape(-1).tolist():
            g = torch.Generator(device=device).manual_seed(int(seed))
            rows.append(torch.rand(shape, generator=g, device=device) * 2 - 1)
        return torch.stack(rows)

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        unbatched = tensordict.batch_dims == 0
        td = tensordict.unsqueeze(0) if unbatched else tensordict
        if td.batch_dims != 1:
            raise EnvError(f"FabriVLAPolicy expects an unbatched or 1-d batch, got {td.batch_size}")
        batch = td.batch_size[0]
        device = self.device
        images = td.get(keys.IMAGE_KEY)
        frames = torch.stack([images.get(cam).to(device) for cam in self.config.cameras], dim=1)  # (B, V, 3, h, w)
        views = frames.shape[1]
        pixels = preprocess_images(frames.flatten(0, 1), self.model.backbone.image_size, crop=self.config.frame_crop)
        instructions = tensordict[keys.INSTRUCTION_KEY]  # a str, or a list of str when batched
        instructions = [instructions] if isinstance(instructions, str) else list(instructions)
        ids, mask = self.prompts(instructions, views, device=device)
        state = td.get(keys.STATE_KEY)[..., : self.config.state_dim].to(device)
        query = self.model.query(pixels, ids, mask, state)
        chunk_n = self.model.sample(query, self._noise(td, batch, device))
        chunk = self.model.action_norm.denormalize(chunk_n)
        out = {
            keys.ACTION_CHUNK_KEY: chunk,
            keys.ACTION_KEY: chunk[:, : self.n_exec, : self.config.valid_action_dims],
            keys.POLICY_CONTEXT_KEY: query.pooled_context,
            keys.POLICY_STATE_KEY: query.state,
        }
        for key, value in out.items():
            td.set(key, value.to(td.device) if td.device is not None else value.cpu())
        return td.squeeze(0) if unbatched else td
