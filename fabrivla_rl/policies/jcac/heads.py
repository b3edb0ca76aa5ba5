"""Residual scale heads: σ_φ ∈ R_+^{H_e x d} from one policy query (§4.1).

All heads read the executed prefix Â (env units, ``(B, H_e, d)``), the mean-pooled fused
context c (``(B, e)``) and the normalised padded state s̃ (``(B, D)``), and return
σ = softplus(·) + σ_min.

* :class:`TransformerScaleHead`: condition token g = f_c([c; s̃]); each executed step
  becomes a token (linear map + temporal embedding), FiLM-modulated by g; a bidirectional
  Transformer over [g; ũ_1..ũ_{H_e}]; a linear read-out per action token.
* :class:`MLPScaleHead`: the ablation: one hidden layer on [c; s̃; flatten(Â)].
* :class:`GlobalScale`: the baseline σ ≡ 1 (a single global radius after calibration).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass
class ScaleHeadConfig:
    kind: str = "transformer"  # transformer | mlp | global
    context_dim: int = 1024  # e
    state_dim: int = 24  # D
    n_exec: int = 5  # H_e
    action_dim: int = 4  # d
    width: int = 128  # token width of the temporal Transformer
    layers: int = 2
    heads: int = 4
    ffn_mult: int = 4
    mlp_hidden: int = 256
    sigma_min: float = 1e-3
    standardize: bool = False  # inputs standardised with the fit split's mean and std (see Standardized)

    def to_dict(self) -> dict:
        return asdict(self)


class TransformerScaleHead(nn.Module):
    def __init__(self, cfg: ScaleHeadConfig):
        super().__init__()
        self.cfg = cfg
        w = cfg.width
        self.condition = nn.Sequential(nn.Linear(cfg.context_dim + cfg.state_dim, w), nn.GELU())  # f_c
        self.step_in = nn.Linear(cfg.action_dim, w)
        self.temporal = nn.Parameter(torch.randn(cfg.n_exec, w) * 0.02)
        self.film = nn.Linear(w, 2 * w)
        layer = nn.TransformerEncoderLayer(
            w, cfg.heads, cfg.ffn_mult * w, dropout=0.0, batch_first=True, norm_first=True, activation="gelu"
        )
        self.encoder = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.out = nn.Linear(w, cfg.action_dim)

    def forward(self, prefix: torch.Tensor, context: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        g = self.condition(torch.cat([context, state], dim=-1))  # (B, w)
        u = self.step_in(prefix) + self.temporal  # (B, H_e, w)
        scale, shift = self.film(g).chunk(2, dim=-1)
        u = u * (1 + scale[:, None]) + shift[:, None]
        tokens = self.encoder(torch.cat([g[:, None], u], dim=1))  # bidirectional: no mask
        return F.softplus(self.out(tokens[:, 1:])) + self.cfg.sigma_min


class MLPScaleHead(nn.Module):
    def __init__(self, cfg: ScaleHeadConfig):
        super().__init__()
        self.cfg = cfg
        n_in = cfg.context_dim + cfg.state_dim + cfg.n_exec * cfg.action_dim
        self.net = nn.Sequential(
            nn.Linear(n_in, cfg.mlp_hidden), nn.GELU(), nn.Linear(cfg.mlp_hidden, cfg.n_exec * cfg.action_dim)
        )

    def forward(self, prefix, context, state):
        x = torch.cat([context, state, prefix.flatten(1)], dim=-1)
        out = self.net(x).view(-1, self.cfg.n_exec, self.cfg.action_dim)
        return F.softplus(out) + self.cfg.sigma_min


class GlobalScale(nn.Module):
    def __init__(self, cfg: ScaleHeadConfig):
        super().__init__()
        self.cfg = cfg

    def forward(self, prefix, context, state):
        return torch.ones_like(prefix)


HEADS = {"transformer": TransformerScaleHead, "mlp": MLPScaleHead, "global": GlobalScale}


class Standardized(nn.Module):
    """A head whose inputs (context, state, prefix) are standardised per entry first.

    The pooled context of a small policy has entries of very different scales, which a
    softplus head fit with a few thousand decisions may not undo on its own; the statistics
    come from the fit split only (:meth:`set_statistics`) and are saved with the weights.
    σ stays in env action units: only the inputs are rescaled.
    """

    def __init__(self, head: nn.Module, cfg: ScaleHeadConfig):
        super().__init__()
        self.cfg, self.head = cfg, head
        for name, shape in (
            ("context", (cfg.context_dim,)),
            ("state", (cfg.state_dim,)),
            ("prefix", (cfg.n_exec, cfg.action_dim)),
        ):
            self.register_buffer(f"{name}_mean", torch.zeros(shape))
            self.register_buffer(f"{name}_std", torch.ones(shape))

    def set_statistics(self, prefix: torch.Tensor, context: torch.Tensor, state: torch.Tensor) -> None:
        for name, x in (("context", context), ("state", state), ("prefix", prefix)):
            getattr(self, f"{name}_mean").copy_(x.mean(0))
            getattr(self, f"{name}_std").copy_(x.std(0).clamp_min(1e-6))  # constant entries stay finite

    def forward(self, prefix, context, state):
        return self.head(
            (prefix - self.prefix_mean) / self.prefix_std,
            (context - self.context_mean) / self.context_std,
            (state - self.state_mean) / self.state_std,
        )


def make_head(cfg: ScaleHeadConfig) -> nn.Module:
    from fabrivla_rl.errors import ConfigurationError

    if cfg.kind not in HEADS:
        raise ConfigurationError(f"unknown scale head '{cfg.kind}'; choose one of {', '.join(HEADS)}")
    if cfg.sigma_min <= 0 and cfg.kind != "global":
        raise ConfigurationError("sigma_min must be > 0 so that scores stay finite")
    head = HEADS[cfg.kind](cfg)
    return Standardized(head, cfg) if cfg.standardize and cfg.kind != "global" else head


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
