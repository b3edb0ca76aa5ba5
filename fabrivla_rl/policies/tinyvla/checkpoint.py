"""A trained TinyVLA on disk: ``tinyvla.json`` (architecture, cameras, normalisers, training) and weights.

A directory holding ``tinyvla.json`` is a TinyVLA checkpoint; ``--policy DIR`` loads it like a
FabriVLA one (:func:`~fabrivla_rl.policies.loading.load_collection_policy`), and its
fingerprint covers the weights, the normalisers, H_e, the cameras and the image size, so a JCAC
calibration fitted on it is refused by any other policy.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from fabrivla_rl.errors import ConfigurationError, DataError

CONFIG = "tinyvla.json"
WEIGHTS = "model.safetensors"


@dataclass
class TinyVLAConfig:
    """What builds the policy again: the ``TinyVLA`` arguments and the adapter's settings.

    Examples:
        >>> cfg = TinyVLAConfig(suite="libero-safety", cameras=("agentview",), action_dim=7, state_dim=8,
        ...                     chunk_size=16, n_exec=5)
        >>> cfg.image_size, cfg.hidden_dim
        (64, 128)
    """

    suite: str
    cameras: tuple[str, ...]
    action_dim: int
    state_dim: int
    chunk_size: int
    n_exec: int
    image_size: int = 64  # the side the TinyVLA sees (frames of another size are resized)
    hidden_dim: int = 128
    action_noise_std: float = 0.05  # seeded noise on the executed prefix, env units (0: deterministic)
    render_preset: str | None = None  # the frames it was trained on
    state_low: list[float] = field(default_factory=list)  # min-max normalisers (empty: none)
    state_high: list[float] = field(default_factory=list)
    action_low: list[float] = field(default_factory=list)
    action_high: list[float] = field(default_factory=list)
    training: dict = field(default_factory=dict)

    def __post_init__(self):
        self.cameras = tuple(self.cameras)
        if not 1 <= self.n_exec <= self.chunk_size:
            raise ConfigurationError(f"H_e must be in 1..{self.chunk_size} (the chunk), got {self.n_exec}")
        if self.image_size < 8 or self.hidden_dim < 1:
            raise ConfigurationError(
                f"image_size must be >= 8 and hidden_dim >= 1, got {self.image_size}, {self.hidden_dim}"
            )

    @classmethod
    def load(cls, path: str | Path) -> TinyVLAConfig:
        try:
            values = json.loads(Path(path).read_text())
        except (OSError, ValueError) as error:
            raise DataError(f"{path} is not a TinyVLA config: {error}") from None
        return cls(**values)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(asdict(self), indent=2))


def _normalizer(low: list[float], high: list[float]):
    if not low:
        return None
    from fabrivla_rl.policies.fabrivla.processor import Normalizer

    norm = Normalizer(len(low), len(low))
    norm.low.copy_(torch.tensor(low))
    norm.high.copy_(torch.tensor(high))
    return norm


def build_policy(cfg: TinyVLAConfig, n_exec: int | None = None):
    """A fresh (untrained, seeded by the caller) adapter for ``cfg``."""
    from torchrl.modules import TinyVLA

    from fabrivla_rl.policies.tinyvla.adapter import TinyVLAPolicy

    vla = TinyVLA(action_dim=cfg.action_dim, chunk_size=cfg.chunk_size, hidden_dim=cfg.hidden_dim)
    return TinyVLAPolicy(
        vla,
        camera=cfg.cameras,
        n_exec=cfg.n_exec if n_exec is None else n_exec,
        image_size=cfg.image_size,
        state_dim=cfg.state_dim,
        state_normalizer=_normalizer(cfg.state_low, cfg.state_high),
        action_normalizer=_normalizer(cfg.action_low, cfg.action_high),
        action_noise_std=cfg.action_noise_std,
    )


def is_tinyvla_checkpoint(path: str | Path) -> bool:
    return (Path(path) / CONFIG).is_file()


def save_tinyvla(policy, cfg: TinyVLAConfig, path: str | Path) -> None:
    """Write ``tinyvla.json`` and the TinyVLA's weights into ``path`` (created)."""
    from safetensors.torch import save_file

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    save_file({k: v.detach().cpu().contiguous() for k, v in policy.vla.state_dict().items()}, str(path / WEIGHTS))
    cfg.save(path / CONFIG)


def load_tinyvla(path: str | Path, n_exec: int | None = None):
    """``(policy, config)`` of a checkpoint directory, at its own H_e unless ``n_exec`` is given."""
    from safetensors.torch import load_file

    path = Path(path)
    cfg = TinyVLAConfig.load(path / CONFIG)
    if not (path / WEIGHTS).is_file():
        raise DataError(f"{path} has {CONFIG} but no {WEIGHTS}")
    policy = build_policy(cfg, n_exec)
    policy.vla.load_state_dict(load_file(str(path / WEIGHTS)))
    return policy.eval(), cfg
