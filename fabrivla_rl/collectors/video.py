"""Per-episode videos at the control rate: every simulator step rendered, H.264 MP4.

With ``collect --video`` each episode env gets a :class:`ControlFrameRecorder` beneath the
chunk executor (the outermost control-step transform): it asks the simulator to render at
every control step, not only at the last step of each prefix, and keeps those frames (the
cameras side by side). When the episode ends, the worker that ran it writes
``OUT/videos/<item>.mp4`` at the suite's control rate (renamed into place: a killed run
leaves no partial file). Rendering every step costs time; the episodes themselves are the
ones a run without video has, bit for bit (the frames the policy sees are rendered at the
same steps, and rendering does not touch the simulation). Decision-level observation
perturbations (``brightness@…``, state noise) change what the policy sees, not the
simulator's frames, so they are not in the video.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from fabrivla_rl import keys

_RENDER = torch.tensor(True)


def side_by_side(images: TensorDictBase) -> torch.Tensor:
    """``(..., 3, H, W·V)`` uint8: the cameras side by side, in camera-name order."""
    return torch.cat([images.get(c) for c in sorted(images.keys())], dim=-1)


class ControlFrameRecorder(Transform):
    """A control-step transform that renders every step and keeps the episode's frames.

    Simulator cloning (expert look-aheads) snapshots and restores it like any other part of
    the stack, so frames of a look-ahead never enter the episode's video.

    Examples:
        >>> recorder = ControlFrameRecorder()
        >>> env = make_decision_env("mt50", "reach-v3", control_transforms=[recorder])
        >>> td = env.reset(); td["action"] = torch.zeros(5, 4); env.step(td)
        >>> len(recorder.frames)            # the reset frame and one per control step
        6
    """

    def __init__(self):
        super().__init__(in_keys=[], out_keys=[])
        self.frames: list[torch.Tensor] = []

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(keys.RENDER_REQUEST_KEY, _RENDER)
        return tensordict

    def _keep(self, tensordict: TensorDictBase) -> None:
        images = tensordict.get(keys.IMAGE_KEY, None)
        if images is not None:
            self.frames.append(side_by_side(images))

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._keep(next_tensordict)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self.frames = []
        self._keep(tensordict_reset)
        return tensordict_reset

    def snapshot_state(self):
        return len(self.frames)

    def restore_state(self, state) -> None:
        del self.frames[state:]


def write_video(frames: list[torch.Tensor], path: Path, fps: float) -> None:
    """H.264 (yuv420p, so browsers play it) from ``(3, H, W)`` uint8 frames; renamed into place."""
    import imageio.v3 as iio

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.mp4")
    video = torch.stack(frames).permute(0, 2, 3, 1).contiguous().numpy()
    iio.imwrite(tmp, video, fps=fps, codec="libx264", pixelformat="yuv420p")
    tmp.replace(path)


def read_video_frames(path: Path) -> int:
    """How many frames an MP4 holds (decoded: the check that it plays)."""
    import imageio.v3 as iio

    return sum(1 for _ in iio.imiter(path))


def decision_frames(rows: TensorDictBase) -> list[torch.Tensor]:
    """One frame per decision plus the last: what a vectorized run (no control-step transforms) can show."""
    from fabrivla_rl.errors import ConfigurationError

    images = rows.get(keys.IMAGE_KEY, None)
    if images is None:
        raise ConfigurationError("video needs cameras; this run renders none", settings=("video",))
    frames = list(side_by_side(images).unbind(0))
    final = rows.get(("next", *keys.IMAGE_KEY), None)
    if final is not None:
        frames.append(side_by_side(final)[-1])
    return frames


def write_episode_video(rows: TensorDictBase, path: Path, fps: float) -> None:
    """The decision-rate video of a vectorized run's episode (its env has no control-step recorder)."""
    write_video(decision_frames(rows), path, fps)
