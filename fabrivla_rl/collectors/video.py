"""Per-episode videos from the frames the policy saw (one frame per decision, plus the last)."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase

from fabrivla_rl import keys
from fabrivla_rl.errors import ConfigurationError


def episode_frames(rows: TensorDictBase) -> torch.Tensor:
    """``(T, H, W*views, 3)`` uint8: every decision's cameras side by side, then the final frame."""
    images = rows.get(keys.IMAGE_KEY, None)
    if images is None:
        raise ConfigurationError("video needs cameras; this run renders none", settings=("video",))
    cams = sorted(images.keys())
    frames = torch.cat([images.get(c) for c in cams], dim=-1)  # (N, 3, H, W*V)
    final = rows.get(("next", *keys.IMAGE_KEY), None)
    if final is not None:
        frames = torch.cat([frames, torch.cat([final.get(c)[-1:] for c in cams], dim=-1)])
    return frames.permute(0, 2, 3, 1).contiguous()


def write_episode_video(rows: TensorDictBase, path: Path, fps: int) -> None:
    import imageio.v3 as iio

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.mp4")
    iio.imwrite(tmp, episode_frames(rows).numpy(), fps=fps, codec="libx264")
    tmp.replace(path)
