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



class CameraRenderer:
    """Renders a fixed set of named cameras of one MuJoCo model into uint8 CHW tensors.

    ``rotate_180``: cameras whose MJCF frame renders the scene upside down (a property of
    the suite's scene); their frames are rotated by 180 degrees so that every image is
    upright. Frames of the other cameras are flipped vertically only (OpenGL reads the
    bottom row first).

    Built on MuJoCo's low-level API rather than :class:`mujoco.Renderer`, whose
    ``close`` (also run by its ``__del__``) destroys its GL context *before* freeing its
    render context: the textures and framebuffers are then deleted in whichever context
    is current, i.e. another live renderer's, whose frames turn blank and stop changing
    (the "stale renderer" bug). Here the own context is made current before anything
    is freed, and at every render.
    """

    def __init__(self, model: mujoco.MjModel, cameras: tuple[str, ...], height: int, width: int,
                 rotate_180: frozenset[str] = frozenset()):  # fmt: skip
        known = [model.camera(i).name for i in range(model.ncam)]
        unknown = [c for c in cameras if c not in known]
        if unknown:
            raise ConfigurationError(f"unknown camera(s) {unknown}; this scene has {known}")
        if len(set(cameras)) != len(cameras):
            raise ConfigurationError(f"duplicate camera names in {list(cameras)}")
        if height < 8 or width < 8:
            raise ConfigurationError(f"image size must be at least 8x8, got {height}x{width}")
        self.cameras = tuple(cameras)
        self.rotate_180 = frozenset(rotate_180)
        self.height, self.width = height, width
        self.render_count = 0
        self._model = model
        self._gl = None
        # the offscreen framebuffer must hold the image
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        try:
            self._gl = mujoco.GLContext(width, height)
            self._gl.make_current()
            self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        except Exception as err:  # the GL backend is missing or broken
            backend = getattr(mujoco, "GLContext", None)
            backend = backend.__module__ if backend is not None else "none"
            raise EnvError(
                f"cannot start MuJoCo rendering (MUJOCO_GL={os.environ.get('MUJOCO_GL')}, "
                f"mujoco loaded {backend}): {err}. Import fabrivla_rl before torchrl/mujoco, "
                "and on Debian install software rendering with: apt-get install -y libosmesa6"
            ) from err
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)
        self._scene = mujoco.MjvScene(model, maxgeom=10_000)
        self._option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._cams = []
        for name in self.cameras:
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED.value
            cam.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA.value, name)
            self._cams.append(cam)

    def render(self, data: mujoco.MjData) -> dict[str, torch.Tensor]:
        """One upright uint8 ``(3, H, W)`` frame per camera."""
        if self._gl is None:
            raise EnvError("render after close")
        self._gl.make_current()
        frames = {}
        for name, cam in zip(self.cameras, self._cams):
            mujoco.mjv_updateScene(
                self._model, data, self._option, None, cam, mujoco.mjtCatBit.mjCAT_ALL.value, self._scene
            )
            mujoco.mjr_render(self._rect, self._scene, self._context)
            pixels = np.empty((self.height, self.width, 3), dtype=np.uint8)
            mujoco.mjr_readPixels(pixels, None, self._rect, self._context)
            # OpenGL reads bottom row first; cameras in rotate_180 are mounted upside down
            pixels = pixels[:, ::-1] if name in self.rotate_180 else pixels[::-1]
            frames[name] = torch.from_numpy(np.ascontiguousarray(pixels.transpose(2, 0, 1)))
        self.render_count += 1
        return frames

    def close(self) -> None:
        """Free the render context inside its own GL context, then the GL context."""
        if self._gl is not None:
            self._gl.make_current()
            self._context.free()
            self._gl.free()
            self._gl = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: GL may already be gone
            pass


def set_render_threads(threads: int) -> None:
    """Make this process's software renderer use ``threads`` threads, unless the user chose a number.

    Effective only before the process creates its first GL context (llvmpipe fixes its
    thread count then); worker processes call it before they build their simulators.
    """
    os.environ.setdefault("LP_NUM_THREADS", str(max(1, int(threads))))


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
