"""A lean Euler sampler for the flow head: the same arithmetic as ``FlowHead.velocity`` with
the per-step overhead removed.

At batch 1 on a CPU a step of the head is a few hundred small kernels, so Python and
dispatch overhead dominate. Per query this precomputes what does not change across the N
steps — the time embeddings of all N step times, the position + embodiment term, the
cross-attention mask — and per model the fused self-attention Q/K/V weights (concatenated
at load time; checkpoint keys do not change). Each step then calls the functional ops
directly (no ``nn.Module`` dispatch). Results equal ``FlowHead.velocity`` to float round-off
(the fused Q/K/V product may sum in another order); ``tests/policies/test_sampler.py``
checks it at tiny, small and paper dims.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from fabrivla_rl.policies.fabrivla.head import ContextCache, FlowHead, time_embedding
from fabrivla_rl.policies.fabrivla.parameterisation import bounded_clean


class _Block:
    """One head block's parameters, as tensors (self-attention Q/K/V fused)."""

    def __init__(self, block):
        ca = block.cross_attn
        self.heads = ca.heads
        self.self_attention = block.has_self_attention
        if self.self_attention:
            sa = block.self_attn
            self.ln_self = (block.norm_self.weight, block.norm_self.bias, block.norm_self.eps)
            self.qkv_w = torch.cat([sa.q.weight, sa.k.weight, sa.v.weight])
            self.qkv_b = torch.cat([sa.q.bias, sa.k.bias, sa.v.bias])
            self.so = (sa.o.weight, sa.o.bias)
            self.gate = block.gate
        self.ln_cross = (block.norm_cross.weight, block.norm_cross.bias, block.norm_cross.eps)
        self.cq, self.co = (ca.q.weight, ca.q.bias), (ca.o.weight, ca.o.bias)
        self.ln_ffn = (block.norm_ffn.weight, block.norm_ffn.bias, block.norm_ffn.eps)
        self.f1, self.f2 = (block.ffn[0].weight, block.ffn[0].bias), (block.ffn[2].weight, block.ffn[2].bias)


def _heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    b, n, w = x.shape
    return x.view(b, n, heads, w // heads).transpose(1, 2)


def _merge(x: torch.Tensor) -> torch.Tensor:
    b, h, n, dh = x.shape
    return x.transpose(1, 2).reshape(b, n, h * dh)


class EulerSampler:
    """N uniform Euler steps of one query's velocity field, with the per-step constants precomputed.

    Examples:
        >>> sampler = EulerSampler(model.head)            # once per model (after loading)
        >>> x = sampler.sample(query.cache, embodiment, noise, steps=50, valid_dims=4)
    """

    def __init__(self, head: FlowHead):
        self.head = head
        self.blocks = [_Block(b) for b in head.blocks]
        self.width = head.position.shape[-1]
        # the fused Q/K/V weights are copies: remember the versions of what they were copied from
        self._sources = [
            (p, p._version)
            for b in head.blocks
            if b.has_self_attention
            for lin in (b.self_attn.q, b.self_attn.k, b.self_attn.v)
            for p in (lin.weight, lin.bias)
        ]

    def stale(self) -> bool:
        """Whether any self-attention weight changed in place since the fused copies were made (training)."""
        return any(p._version != version for p, version in self._sources)

    def velocity(
        self, x: torch.Tensor, temb: torch.Tensor, base: torch.Tensor, cache: ContextCache, mask: torch.Tensor
    ) -> torch.Tensor:
        """The velocity at ``x`` given the step's time embedding ``temb`` (``(1, 1, e)``) and ``base``
        (position + embodiment, ``(B, H, e)``)."""
        head = self.head
        h1 = F.silu(F.linear(x, head.action_in[0].weight, head.action_in[0].bias))
        a = F.linear(h1, head.action_in[2].weight, head.action_in[2].bias) + base
        w = self.width
        for blk, kv in zip(self.blocks, cache.kv):
            if blk.self_attention:
                h = F.layer_norm(a, (w,), *blk.ln_self)
                q, k, v = F.linear(h, blk.qkv_w, blk.qkv_b).split(w, dim=-1)
                sa = F.scaled_dot_product_attention(_heads(q, blk.heads), _heads(k, blk.heads), _heads(v, blk.heads))
                a = a + blk.gate * F.linear(_merge(sa), *blk.so)
            q = _heads(F.linear(F.layer_norm(a, (w,), *blk.ln_cross), *blk.cq), blk.heads)
            ca = F.scaled_dot_product_attention(q, kv[0], kv[1], attn_mask=mask)
            a = a + F.linear(_merge(ca), *blk.co)
            f = F.gelu(F.linear(F.layer_norm(a, (w,), *blk.ln_ffn) + temb, *blk.f1))
            a = a + F.linear(f, *blk.f2)
        pooled = F.linear(
            F.layer_norm(a, (w,), head.out_norm.weight, head.out_norm.bias, head.out_norm.eps).flatten(1),
            head.pool.weight,
            head.pool.bias,
        )
        out = F.linear(
            F.gelu(F.linear(pooled, head.out[0].weight, head.out[0].bias)), head.out[2].weight, head.out[2].bias
        )
        return out.view(-1, head.cfg.horizon, head.cfg.action_dim)

    @torch.inference_mode()
    def sample(
        self, cache: ContextCache, embodiment: torch.Tensor, noise: torch.Tensor, steps: int, valid_dims: int
    ) -> torch.Tensor:
        """Integrate from t=0 (``noise``) to t=1; padded dims follow their training target (see
        :meth:`~fabrivla_rl.policies.fabrivla.model.FabriVLA.sample`)."""
        head = self.head
        base = head.position[None] + head.embodiment(embodiment)[:, None, :]
        times = torch.tensor([i / steps for i in range(steps)], device=noise.device)  # as the reference loop
        tembs = time_embedding(times, self.width, head.cfg.time_scale)[:, None, None, :]  # (N, 1, 1, e)
        mask = cache.mask[:, None, None, :]
        pad_velocity = -noise[..., valid_dims:]
        clean, bound = head.cfg.prediction == "clean", head.cfg.clean_bound
        x = noise
        for i in range(steps):
            v = self.velocity(x, tembs[i], base, cache, mask)
            if clean:  # the output is the clean chunk â: v = (â − x) / (1 − t)
                v = (bounded_clean(v, bound) - x) / (1 - i / steps)
            v[..., valid_dims:] = pad_velocity
            x = x + v / steps
        return x
