"""Off-screen camera rendering for MuJoCo scenes, with a deliberate image orientation.

The OpenGL backend is chosen when mujoco is first imported (see :mod:`fabrivla_rl._gl`).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import mujoco
import numpy as np
import torch

from fabrivla_rl.errors import ConfigurationError, EnvError

#: Cameras whose MJCF frame renders the scene upside down; we rotate them by 180 degrees
#: so that every image is upright (floor at the bottom, robot base towards the viewer).
#: This matches LeRobot's handling of Meta-World's ``corner2`` camera.
ROTATE_180 = frozenset({"corner", "corner2", "corner3", "corner4"})


class CameraRenderer:
    """Renders a fixed set of named cameras of one MuJoCo model into uint8 CHW tensors.

    One :class:`mujoco.Renderer` (hence one GL context) serves every camera of the env;
    it is made current at every render, so several envs in one process never share a
    stale context.
    """

    def __init__(self, model: mujoco.MjModel, cameras: tuple[str, ...], height: int, width: int):
        known = [model.camera(i).name for i in range(model.ncam)]
        unknown = [c for c in cameras if c not in known]
        if unknown:
            raise ConfigurationError(f"unknown camera(s) {unknown}; this scene has {known}")
        if len(set(cameras)) != len(cameras):
            raise ConfigurationError(f"duplicate camera names in {list(cameras)}")
        if height < 8 or width < 8:
            raise ConfigurationError(f"image size must be at least 8x8, got {height}x{width}")
        self.cameras = tuple(cameras)
        self.height, self.width = height, width
        try:
            self._renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as err:  # the GL backend is missing or broken
            backend = getattr(mujoco, "GLContext", None)
            backend = backend.__module__ if backend is not None else "none"
            raise EnvError(
                f"cannot start MuJoCo rendering (MUJOCO_GL={os.environ.get('MUJOCO_GL')}, "
                f"mujoco loaded {backend}): {err}. Import fabrivla_rl before torchrl/mujoco, "
                "and on Debian install software rendering with: apt-get install -y libosmesa6"
            ) from err
        self.render_count = 0

    def render(self, data: mujoco.MjData) -> dict[str, torch.Tensor]:
        """One upright uint8 ``(3, H, W)`` frame per camera."""
        frames = {}
        for cam in self.cameras:
            self._renderer.update_scene(data, camera=cam)
            img = self._renderer.render()
            if cam in ROTATE_180:
                img = img[::-1, ::-1]
            frames[cam] = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))
        self.render_count += 1
        return frames

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


@contextlib.contextmanager
def render_threads_per_worker(num_workers: int) -> Iterator[None]:
    """Give each of ``num_workers`` processes started inside this block its share of cores.

    llvmpipe (software OpenGL) starts one render thread per core in *every* process, so
    parallel workers on a small machine fight over them. Inside the block,
    ``LP_NUM_THREADS`` is ``cores // num_workers`` (inherited by spawned workers), unless
    the user has set it.
    """
    previous = os.environ.get("LP_NUM_THREADS")
    if previous is None:
        os.environ["LP_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // max(1, num_workers)))
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("LP_NUM_THREADS", None)
