"""The gated self-attention flow-matching head (§3.3).

Per block: A' = A + λ·SelfAttn(LN(A)) with a scalar gate λ initialised to 0;
A'' = A' + CrossAttn(LN(A'), C); A''' = A'' + FFN(LN(A'') + TimeEmb(t)). Then LayerNorm,
flatten over the horizon, a learned pooling projection R^{He} -> R^e and a two-layer MLP
to the velocity field in R^{H x D}. The state is one extra context token.

Cross-attention keys and values depend only on the context, so :meth:`FlowHead.prepare`
computes them once per query and every Euler step reuses them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from fabrivla_rl.policies.fabrivla.config import HeadConfig


def time_embedding(t: torch.Tensor, width: int, scale: float) -> torch.Tensor:
    """Sinusoidal encoding of the flow time ``t`` (shape ``(B,)``) into ``(B, width)``."""
    half = width // 2
    freqs = torch.exp(-math.log(10_000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = (t.float() * scale)[:, None] * freqs[None]
    emb = torch.cat([torch.sin(args), torch.cos(args)], dim=-1)
    return F.pad(emb, (0, width - 2 * half))


class Attention(nn.Module):
    """Multi-head attention with separate key/value projection so K, V can be cached."""

    def __init__(self, width: int, heads: int):
        super().__init__()
        if width % heads:
            raise ValueError(f"width {width} is not divisible by {heads} heads")
        self.heads = heads
        self.q, self.k, self.v, self.o = (nn.Linear(width, width) for _ in range(4))

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        b, n, w = x.shape
        return x.view(b, n, self.heads, w // self.heads).transpose(1, 2)

    def keys_values(self, source: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self._split(self.k(source)), self._split(self.v(source))

    def forward(self, x: torch.Tensor, kv: tuple[torch.Tensor, torch.Tensor], mask: torch.Tensor | None = None):
        q = self._split(self.q(x))
        attn_mask = None if mask is None else mask[:, None, None, :]
        out = F.scaled_dot_product_attention(q, kv[0], kv[1], attn_mask=attn_mask)
        b, h, n, dh = out.shape
        return self.o(out.transpose(1, 2).reshape(b, n, h * dh))


class HeadBlock(nn.Module):
    """One head block; ``self_attention=False`` builds it without the gated self-attention path
    (the §5.4 ablation: no LayerNorm, attention or gate λ, so nothing of it is trained or saved)."""

    def __init__(self, width: int, heads: int, ffn_mult: int, self_attention: bool = True):
        super().__init__()
        self.has_self_attention = self_attention
        if self_attention:
            self.norm_self = nn.LayerNorm(width)
            self.self_attn = Attention(width, heads)
            self.gate = nn.Parameter(torch.zeros(()))  # λ
        self.norm_cross = nn.LayerNorm(width)
        self.cross_attn = Attention(width, heads)
        self.norm_ffn = nn.LayerNorm(width)
        self.ffn = nn.Sequential(nn.Linear(width, ffn_mult * width), nn.GELU(), nn.Linear(ffn_mult * width, width))

    def forward(self, a, time_emb, context_kv, context_mask, self_attention: bool = True):
        if self_attention and self.has_self_attention:
            h = self.norm_self(a)
            a = a + self.gate * self.self_attn(h, self.self_attn.keys_values(h))
        a = a + self.cross_attn(self.norm_cross(a), context_kv, context_mask)
        return a + self.ffn(self.norm_ffn(a) + time_emb[:, None, :])


@dataclass
class ContextCache:
    """What one query contributes to every Euler step: per-block K, V and the key mask."""

    kv: list[tuple[torch.Tensor, torch.Tensor]]
    mask: torch.Tensor
    tokens: torch.Tensor  # the context with the state token appended (for recomputation)


class FlowHead(nn.Module):
    def __init__(self, width: int, cfg: HeadConfig):
        super().__init__()
        self.cfg = cfg
        h, d = cfg.horizon, cfg.action_dim
        self.embodiment = nn.Embedding(cfg.embodiments, width)
        # multi-embodiment action encoder: shared MLP over the padded action + embodiment token
        self.action_in = nn.Sequential(nn.Linear(d, width), nn.SiLU(), nn.Linear(width, width))
        self.position = nn.Parameter(torch.randn(h, width) * 0.02)
        self.state_in = nn.Linear(d, width)
        self.blocks = nn.ModuleList(
            HeadBlock(width, cfg.heads, cfg.ffn_mult, cfg.gated_self_attention) for _ in range(cfg.blocks)
        )
        self.out_norm = nn.LayerNorm(width)
        self.pool = nn.Linear(h * width, width)
        self.out = nn.Sequential(nn.Linear(width, width), nn.GELU(), nn.Linear(width, h * d))

    def prepare(self, context: torch.Tensor, mask: torch.Tensor, state: torch.Tensor, embodiment: torch.Tensor):
        """Append the state token to the context and cache every block's cross-attention K, V."""
        state_token = self.state_in(state) + self.embodiment(embodiment)
        tokens = torch.cat([context, state_token[:, None, :]], dim=1)
        full_mask = torch.cat([mask, mask.new_ones(mask.shape[0], 1)], dim=1)
        kv = [block.cross_attn.keys_values(tokens) for block in self.blocks]
        return ContextCache(kv=kv, mask=full_mask, tokens=tokens)

    def velocity(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        cache: ContextCache,
        embodiment: torch.Tensor,
        recompute_kv: bool = False,
    ) -> torch.Tensor:
        """v_θ(x_t, t | context) in R^{B x H x D}; ``recompute_kv`` is for benchmarking only."""
        width = self.position.shape[-1]
        a = self.action_in(x_t) + self.position[None] + self.embodiment(embodiment)[:, None, :]
        temb = time_embedding(t, width, self.cfg.time_scale)
        for block, kv in zip(self.blocks, cache.kv):
            if recompute_kv:
                kv = block.cross_attn.keys_values(cache.tokens)
            a = block(a, temb, kv, cache.mask)
        pooled = self.pool(self.out_norm(a).flatten(1))
        return self.out(pooled).view(-1, self.cfg.horizon, self.cfg.action_dim)
