"""Off-screen camera rendering for MuJoCo scenes, with a deliberate image orientation.

The OpenGL backend is chosen when mujoco is first imported (see :mod:`fabrivla_rl._gl`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Iterator

import mujoco
import numpy as np
import torch

from fabrivla_rl.data.atomic import LEGACY_PRESET  # what a record without a preset was rendered with
from fabrivla_rl.envs.gl_state import free_in_own_context, kept_gl_context, own_gl_context
from fabrivla_rl.errors import ConfigurationError, EnvError


@dataclasses.dataclass(frozen=True)
class RenderPreset:
    """Render settings that cost CPU time and change pixels, chosen per env and recorded with runs.

    ``None`` keeps what the scene's model says. ``buffer="image"`` sizes the offscreen
    framebuffer to the image (MuJoCo's default is 640×480 whatever the image size).
    """

    name: str
    shadow_size: int | None = None  # model.vis.quality.shadowsize
    samples: int | None = None  # model.vis.quality.offsamples (multisampling)
    buffer: str = "model"  # "model": at least the model's offscreen size; "image": exactly the image
    shadows: bool = True

    def apply(self, model: mujoco.MjModel, height: int, width: int) -> None:
        """Set the model's visual options; call before creating the render context."""
        if self.shadow_size is not None:
            model.vis.quality.shadowsize = self.shadow_size
        if self.samples is not None:
            model.vis.quality.offsamples = self.samples
        if self.buffer == "image":
            model.vis.global_.offwidth, model.vis.global_.offheight = width, height
        else:  # the offscreen framebuffer must hold the image
            model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
            model.vis.global_.offheight = max(model.vis.global_.offheight, height)


#: ``legacy``: the scene's own settings (MT50: 4096² shadow map, 4× MSAA, 640×480 buffer),
#: bit for bit what runs, datasets and checkpoints without a preset were made with.
#: ``faithful``: a 1024² shadow map, the rest as legacy (images within a fraction of a grey
#: level of legacy). ``fast``: the cheapest settings that keep shadows (512² shadow map, no
#: MSAA, a buffer the size of the image). Measured in ``benchmarks/bench_render.py``.
RENDER_PRESETS: dict[str, RenderPreset] = {
    p.name: p
    for p in (
        RenderPreset("legacy"),
        RenderPreset("faithful", shadow_size=1024),
        RenderPreset("fast", shadow_size=512, samples=0, buffer="image"),
    )
}
#: The preset of new datasets, checkpoints and expert runs: a third of legacy's frame time
#: (``benchmarks/bench_render.py``). A learned policy is run on the frames it was trained on
#: (its checkpoint's preset; legacy when it has none) unless a preset is asked for, so the
#: default changes no committed result; ``faithful`` is there to extend a legacy dataset.
DEFAULT_PRESET = "fast"


def preset_for(policy_preset: str | None, asked: str | None = None) -> str:
    """The preset a run renders with: the one asked for, else the policy's own (the frames it was
    trained on), else :data:`DEFAULT_PRESET` — the same rule for collection and for expert-state
    decisions, so a policy without a preset is calibrated on the frames it is deployed on."""
    return asked or policy_preset or DEFAULT_PRESET


def render_preset(name: str | RenderPreset) -> RenderPreset:
    if isinstance(name, RenderPreset):
        return name
    if name not in RENDER_PRESETS:
        raise ConfigurationError(f"unknown render preset '{name}'; choose one of {', '.join(RENDER_PRESETS)}")
    return RENDER_PRESETS[name]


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
    is freed, and at every render, and the caller's context is current again afterwards
    (:mod:`fabrivla_rl.envs.gl_state`).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        cameras: tuple[str, ...],
        height: int,
        width: int,
        rotate_180: frozenset[str] = frozenset(),
        preset: str | RenderPreset = LEGACY_PRESET,
    ):
        known = [model.camera(i).name for i in range(model.ncam)]
        unknown = [c for c in cameras if c not in known]
        if unknown:
            raise ConfigurationError(f"unknown camera(s) {unknown}; this scene has {known}")
        if len(set(cameras)) != len(cameras):
            raise ConfigurationError(f"duplicate camera names in {list(cameras)}")
        if height < 8 or width < 8:
            raise ConfigurationError(f"image size must be at least 8x8, got {height}x{width}")
        self.cameras = tuple(cameras)
        self.preset = render_preset(preset)
        self.rotate_180 = frozenset(rotate_180)
        self.height, self.width = height, width
        self.render_count = 0
        self._model = model
        self._gl = None
        self.preset.apply(model, height, width)
        try:
            with kept_gl_context():
                self._gl = mujoco.GLContext(width, height)
                self._gl.make_current()
                self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
                mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)
        except Exception as err:  # the GL backend is missing or broken
            backend = getattr(mujoco, "GLContext", None)
            backend = backend.__module__ if backend is not None else "none"
            raise EnvError(
                f"cannot start MuJoCo rendering (MUJOCO_GL={os.environ.get('MUJOCO_GL')}, "
                f"mujoco loaded {backend}): {err}. Import fabrivla_rl before torchrl/mujoco, "
                "and on Debian install software rendering with: apt-get install -y libosmesa6"
            ) from err
        self._scene = mujoco.MjvScene(model, maxgeom=10_000)
        self._option = mujoco.MjvOption()
        if not self.preset.shadows:
            self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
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
        with own_gl_context(self._gl):
            return self._render(data)

    def _render(self, data: mujoco.MjData) -> dict[str, torch.Tensor]:
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)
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
            gl, self._gl = self._gl, None
            free_in_own_context(gl, self._context)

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
    ``LP_NUM_THREADS`` is the thread budget's share, ``cores // num_workers``
    (:func:`fabrivla_rl.threads.budget`; inherited by spawned workers), unless the user has set it.
    """
    from fabrivla_rl.threads import budget

    previous = os.environ.get("LP_NUM_THREADS")
    if previous is None:
        os.environ["LP_NUM_THREADS"] = str(budget("query", env_workers=max(1, num_workers)).render_threads)
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("LP_NUM_THREADS", None)
