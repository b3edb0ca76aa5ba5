"""Training-time image augmentation: a random crop resized back, and colour jitter.

The ranges are the recipe of diffusion policy's timm image encoder as published with UMI
(``policy.obs_encoder.transforms``: ``RandomCrop`` of 0.95 of the side, resized back, then
torchvision's ``ColorJitter(brightness=0.3, contrast=0.4, saturation=0.5, hue=0.08)``), fixed
before any evaluation. They are applied with torchvision's definitions (a factor drawn from
``[1 - x, 1 + x]``; contrast blends with the mean grey level, saturation with the grey image),
in a fixed order (brightness, contrast, saturation, hue); the hue shift is a rotation of the
chroma plane in YIQ space (torchvision goes through HSV; the two agree to first order).

Every parameter of sample ``j`` at optimiser step ``s`` is drawn from a generator keyed by
``(seed, s, j)`` (:func:`~fabrivla_rl.policies.fabrivla.batches.keyed_generator`), so an
augmented run is the same on any number of processes and resumes exactly. torchvision does
not import beside this project's torch, hence the few lines here.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F

from fabrivla_rl.errors import ConfigurationError

#: The published recipe the defaults come from.
RECIPE = "diffusion policy / UMI timm encoder: RandomCrop 0.95 + ColorJitter(0.3, 0.4, 0.5, 0.08)"

_TO_YIQ = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])


@dataclass(frozen=True)
class Augmentation:
    """Per-image random crop and colour jitter of uint8 frames ``(B, V, 3, h, w)``.

    Examples:
        >>> aug = Augmentation()                      # the published recipe's ranges
        >>> out = aug(frames, [torch.Generator().manual_seed(j) for j in range(len(frames))])
        >>> Augmentation.from_dict(aug.to_dict()) == aug
        True
    """

    crop: float = 0.95  # side of the random crop, as a fraction (resized back to the frame size)
    brightness: float = 0.3
    contrast: float = 0.4
    saturation: float = 0.5
    hue: float = 0.08  # in turns of the colour wheel, at most 0.5

    def __post_init__(self):
        if not 0 < self.crop <= 1:
            raise ConfigurationError(f"augmentation crop must be in (0, 1], got {self.crop}")
        if min(self.brightness, self.contrast, self.saturation) < 0 or not 0 <= self.hue <= 0.5:
            raise ConfigurationError("augmentation jitter ranges must be >= 0 (hue at most 0.5)")

    def to_dict(self) -> dict:
        return asdict(self) | {"recipe": RECIPE}

    @classmethod
    def from_dict(cls, values: dict) -> Augmentation:
        return cls(**{k: v for k, v in values.items() if k != "recipe"})

    def _draws(self, generator: torch.Generator, views: int) -> torch.Tensor:
        """Per view: crop x, crop y (in [0, 1]), then the four jitter values."""
        u = torch.rand(views, 6, generator=generator)
        spans = torch.tensor([self.brightness, self.contrast, self.saturation, self.hue])
        jitter = (u[:, 2:] * 2 - 1) * spans
        jitter[:, :3] += 1  # factors around 1; the hue shift around 0
        return torch.cat([u[:, :2], jitter.clamp_min(torch.tensor([0.0, 0.0, 0.0, -0.5]))], dim=1)

    def __call__(self, frames: torch.Tensor, generators: list[torch.Generator]) -> torch.Tensor:
        if frames.dtype != torch.uint8 or frames.dim() != 5:
            raise ValueError(f"expected uint8 frames (B, V, 3, h, w), got {tuple(frames.shape)} {frames.dtype}")
        b, v, c, h, w = frames.shape
        params = torch.stack([self._draws(g, v) for g in generators]).flatten(0, 1)  # (B·V, 6)
        x = frames.flatten(0, 1).float() / 255
        x = self._crop(x, params[:, 0], params[:, 1])
        x = _colour(x, params[:, 2], params[:, 3], params[:, 4], params[:, 5])
        return (x * 255).round().clamp(0, 255).to(torch.uint8).view(b, v, c, h, w)

    def _crop(self, x: torch.Tensor, fx: torch.Tensor, fy: torch.Tensor) -> torch.Tensor:
        """A ``crop``-sided window at a random position, resized back (bilinear)."""
        return x if self.crop == 1 else crop_window(x, self.crop, fx, fy)


def crop_window(x: torch.Tensor, side: float, fx: torch.Tensor, fy: torch.Tensor) -> torch.Tensor:
    """Per image of ``(B, 3, h, w)`` float frames: the ``side``-sided window at position ``(fx, fy)`` in
    [0, 1]² (0.5, 0.5: the centre, the view the policy gets at inference), resized back (bilinear)."""
    theta = torch.zeros(x.shape[0], 2, 3, device=x.device)
    theta[:, 0, 0] = theta[:, 1, 1] = side
    theta[:, 0, 2] = (fx * 2 - 1) * (1 - side)  # the window's centre, anywhere it stays inside the frame
    theta[:, 1, 2] = (fy * 2 - 1) * (1 - side)
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)


def _grey(x: torch.Tensor) -> torch.Tensor:
    """ITU-R 601 luma of ``(B, 3, h, w)`` frames, ``(B, 1, h, w)``."""
    return (x[:, 0:1] * 0.299).add_(x[:, 1:2], alpha=0.587).add_(x[:, 2:3], alpha=0.114)


def _colour(x, brightness, contrast, saturation, hue) -> torch.Tensor:
    """torchvision's brightness, contrast and saturation adjustments, then a hue rotation (``x`` in [0, 1])."""
    per_image = (-1, 1, 1, 1)
    x = x.mul(brightness.view(per_image)).clamp_(0, 1)
    mean = _grey(x).mean((2, 3), keepdim=True)
    x = x.mul_(contrast.view(per_image)).add_(mean * (1 - contrast.view(per_image))).clamp_(0, 1)
    grey = _grey(x)
    x = x.mul_(saturation.view(per_image)).add_(grey * (1 - saturation.view(per_image))).clamp_(0, 1)
    angle = hue * 2 * math.pi
    cos, sin = torch.cos(angle), torch.sin(angle)
    rot = torch.zeros(x.shape[0], 3, 3)
    rot[:, 0, 0] = 1
    rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = cos, -sin, sin, cos
    transform = torch.linalg.inv(_TO_YIQ) @ rot @ _TO_YIQ  # (B, 3, 3)
    b, c, h, w = x.shape
    return torch.bmm(transform, x.reshape(b, c, h * w)).view(b, c, h, w).clamp_(0, 1)
