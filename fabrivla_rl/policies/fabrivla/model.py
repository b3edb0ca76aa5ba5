"""FabriVLA: backbone -> fusion -> flow-matching head, with training loss and Euler sampling (§3.5)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from fabrivla_rl.policies.fabrivla.backbone import ShallowFusion, TruncatedBackbone
from fabrivla_rl.policies.fabrivla.config import FabriVLAConfig
from fabrivla_rl.policies.fabrivla.head import ContextCache, FlowHead
from fabrivla_rl.policies.fabrivla.parameterisation import CLEAN_LOSS_FLOOR, as_velocity
from fabrivla_rl.policies.fabrivla.processor import Normalizer


@dataclass
class Query:
    """One backbone pass: the head's cache and the summaries JCAC consumes."""

    cache: ContextCache
    pooled_context: torch.Tensor  # (B, e): mean of the fused context over non-padding tokens
    state: torch.Tensor  # (B, D): normalised, zero-padded state


class FabriVLA(nn.Module):
    def __init__(self, config: FabriVLAConfig):
        super().__init__()
        self.config = config
        self.backbone = TruncatedBackbone(config)
        width = config.width
        self.fusion = ShallowFusion(width, enabled=config.fusion)
        self.head = FlowHead(width, config.head)
        D = config.head.action_dim
        self.action_norm = Normalizer(D, config.valid_action_dims)
        self.state_norm = Normalizer(D, config.state_dim)

    # -- one query ---------------------------------------------------------------
    def context(self, pixel_values, input_ids, attention_mask) -> tuple[torch.Tensor, torch.Tensor]:
        deep, shallow = self.backbone(pixel_values, input_ids, attention_mask)
        return self.fusion(deep, shallow), attention_mask.bool()

    def query(self, pixel_values, input_ids, attention_mask, state: torch.Tensor) -> Query:
        """Run the backbone once and prepare everything the Euler steps reuse."""
        context, mask = self.context(pixel_values, input_ids, attention_mask)
        state_n = self.state_norm.normalize(state.float())
        embodiment = self._embodiment(state.shape[0], state.device)
        cache = self.head.prepare(context, mask, state_n, embodiment)
        weights = mask.unsqueeze(-1).to(context.dtype)
        pooled = (context * weights).sum(1) / weights.sum(1).clamp_min(1)
        return Query(cache=cache, pooled_context=pooled, state=state_n)

    def _embodiment(self, batch: int, device) -> torch.Tensor:
        return torch.full((batch,), self.config.embodiment, dtype=torch.long, device=device)

    # -- training ------------------------------------------------------------------
    def forward(
        self,
        batch: dict,
        noise: tuple[torch.Tensor, torch.Tensor] | None = None,
        generator: torch.Generator | None = None,
        reduction: str = "mean",
        padded_steps: str = "masked",
    ) -> torch.Tensor:
        """The training loss (:meth:`loss`): ``forward`` so that ``DistributedDataParallel`` sees the call."""
        return self.loss(batch, generator=generator, noise=noise, reduction=reduction, padded_steps=padded_steps)

    def loss(
        self,
        batch: dict,
        generator: torch.Generator | None = None,
        noise: tuple[torch.Tensor, torch.Tensor] | None = None,
        reduction: str = "mean",
        padded_steps: str = "masked",
    ) -> torch.Tensor:
        """‖v − (a − ε)‖² over the d valid dims (ε ~ U[-1,1], t ~ Beta(2,2)).

        ``padded_steps`` (:data:`PADDED_STEPS`): ``"masked"`` skips the chunk steps past the
        demonstration's end (TorchRL's ``action_is_pad``); ``"hold"`` trains them too, on their
        target — the last action held (LeRobot's ``do_mask_loss_for_padding=False``), so the
        field is constrained on every step it integrates. ``noise``: the ``(ε, t)`` to use
        (``(B, H, D)``, ``(B,)``); otherwise drawn from ``generator``. ``reduction="sum"``
        returns the sum over the counted elements (the caller divides by a count taken over a
        larger batch: the distributed trainer's global batch; see :func:`loss_weights`).
        """
        q = self.query(batch["pixel_values"], batch["input_ids"], batch["attention_mask"], batch["state"])
        a = self.action_norm.normalize(batch["actions"].float())  # (B, H, D)
        b, h, d_pad = a.shape
        if noise is None:
            eps = torch.rand(a.shape, generator=generator, device=a.device) * 2 - 1
            t = sample_beta22(b, generator, a.device)
        else:
            eps, t = (x.to(a.device) for x in noise)
        x_t = (1 - t)[:, None, None] * eps + t[:, None, None] * a
        out = self.head.velocity(x_t, t, q.cache, self._embodiment(b, a.device))
        v = as_velocity(
            out.float(), x_t, t, self.config.head.prediction, floor=CLEAN_LOSS_FLOOR, bound=self.config.head.clean_bound
        )
        err = (v - (a - eps)).pow(2)[..., : self.config.valid_action_dims]
        valid = loss_weights(batch["action_is_pad"], padded_steps).to(err.dtype)[..., None].expand_as(err)
        total = (err * valid).sum()
        return total if reduction == "sum" else total / valid.sum().clamp_min(1)

    # -- inference -------------------------------------------------------------------
    def sampler(self):
        """The lean Euler sampler of this model's head (rebuilt after in-place weight updates)."""
        from fabrivla_rl.policies.fabrivla.sampler import EulerSampler

        sampler = self.__dict__.get("_euler_sampler")
        if sampler is None or sampler.stale():
            sampler = EulerSampler(self.head)
            self.__dict__["_euler_sampler"] = sampler
        return sampler

    @torch.no_grad()
    def sample(
        self,
        query: Query,
        noise: torch.Tensor,
        steps: int | None = None,
        recompute_kv: bool = False,
        reference: bool = False,
    ):
        """Integrate the velocity field with N uniform Euler steps from t=0 (noise) to t=1.

        The loss never constrains the velocity on the padded dims, so there it is replaced
        by its exact training target (a − ε with a = 0): the padded entries then follow
        x_t = (1 − t) ε as in training instead of drifting out of distribution and
        corrupting the valid dims through the action encoder. Returns the normalised chunk
        ``(B, H, D)`` (padded dims end at 0).

        By default the steps run in :class:`~fabrivla_rl.policies.fabrivla.sampler.EulerSampler`
        (the same arithmetic, less per-step overhead); ``reference=True`` (or ``recompute_kv``,
        for benchmarking) runs this loop over :meth:`FlowHead.velocity` instead.
        """
        steps = steps or self.config.euler_steps
        d = self.config.valid_action_dims
        x = noise
        b = x.shape[0]
        embodiment = self._embodiment(b, x.device)
        if not (reference or recompute_kv):
            return self.sampler().sample(query.cache, embodiment, noise, steps, d)
        for i in range(steps):
            t = torch.full((b,), i / steps, device=x.device)
            out = self.head.velocity(x, t, query.cache, embodiment, recompute_kv=recompute_kv)
            v = as_velocity(out, x, t, self.config.head.prediction, bound=self.config.head.clean_bound)
            v[..., d:] = -noise[..., d:]
            x = x + v / steps
        return x


#: How the loss treats chunk steps past a demonstration's end: skipped, or trained on the held last action.
PADDED_STEPS = ("masked", "hold")


def loss_weights(action_is_pad: torch.Tensor, padded_steps: str) -> torch.Tensor:
    """Which chunk steps ``(B, H)`` the loss counts (1) under the ``padded_steps`` rule."""
    if padded_steps not in PADDED_STEPS:
        raise ValueError(f"padded_steps must be one of {PADDED_STEPS}, got {padded_steps!r}")
    return torch.ones_like(action_is_pad) if padded_steps == "hold" else ~action_is_pad


def sample_beta22(n: int, generator: torch.Generator | None, device) -> torch.Tensor:
    """t ~ Beta(2, 2) from a seeded generator: the median of three U(0,1) draws is Beta(2,2)."""
    u = torch.rand(n, 3, generator=generator, device=device)
    return u.median(dim=1).values
