"""Open a ManiSkill3 simulator, or say in one line why it cannot be opened here.

The only module of the suite that imports ``mani_skill`` (and with it SAPIEN). SAPIEN 3
needs a Vulkan device even for state-only simulation: on a machine without one (no GPU,
or a CPU Vulkan such as Mesa's lavapipe, which lacks ``VK_KHR_external_semaphore_fd``)
every task fails to build; :func:`open_simulator` turns that, a missing install and a
missing CUDA device into one :class:`SimulatorUnavailable` line each.

Examples:
    >>> sim = open_simulator("PickCube-v1", num_envs=64, image_size=(112, 112))   # GPU sim, 64 sub-envs
    >>> sim.num_envs, sim.device
    (64, device(type='cuda', index=0))
"""

from __future__ import annotations

import logging
import os
import warnings

from fabrivla_rl.envs.suites.maniskill.tasks import CONTROL_MODE
from fabrivla_rl.errors import EnvError

INSTALL_HINT = "pip install 'fabrivla_rl[maniskill]'"
#: What SAPIEN says when it finds no usable Vulkan device, and what that means.
_NO_VULKAN = (
    "failed to find a rendering device",
    "vk_khr_external_semaphore_fd",
    "vulkan",
    "vk_error",
    "vk::",
    "errorincompatibledriver",
)
_VULKAN_WHY = (
    "SAPIEN found no usable Vulkan device (it needs one even for state-only simulation: a GPU with its "
    "vendor's Vulkan driver; CPU Vulkan such as lavapipe lacks VK_KHR_external_semaphore_fd)"
)


class SimulatorUnavailable(EnvError):
    """ManiSkill3 (or the device it needs) is missing here; the message says what and why."""


def import_maniskill():
    """``(gymnasium, mani_skill)`` with ManiSkill's tasks registered; one line if it is not installed."""
    try:
        with warnings.catch_warnings():  # SAPIEN warns when it falls back to its own libvulkan
            warnings.simplefilter("ignore")
            import gymnasium
            import mani_skill
            import mani_skill.envs  # noqa: F401  (registers the tasks)
    except ImportError as err:
        raise SimulatorUnavailable(missing_module_message(getattr(err, "name", None) or str(err))) from None
    except Exception as err:  # SAPIEN's native libraries failing to load
        raise SimulatorUnavailable(f"ManiSkill3 is installed but cannot be imported: {_first_line(err)}") from None
    return gymnasium, mani_skill


def missing_module_message(missing: str) -> str:
    """One line for an import of ManiSkill that failed on the module ``missing``."""
    if str(missing).split(".")[0] in ("mani_skill", "gymnasium"):
        return f"ManiSkill3 is not installed ({missing} cannot be imported); install the optional extra: {INSTALL_HINT}"
    return f"ManiSkill3 is installed but its dependency {missing} cannot be imported ({INSTALL_HINT} installs it)"


def explain_failure(task: str, err: BaseException) -> str:
    """One line: why building ``task`` failed (``err`` is what ManiSkill or SAPIEN raised)."""
    text = _first_line(err)
    low = text.lower()
    if any(marker in low for marker in _NO_VULKAN):
        return f"ManiSkill3 cannot build {task} on this machine: {_VULKAN_WHY}; SAPIEN said: {text}"
    if "cuda" in low or "gpu" in low:
        return (
            f"ManiSkill3 cannot build {task} with GPU simulation here: PhysX found no CUDA device (the "
            f"vectorized layout needs one; the batched and per-env layouts run one CPU simulation per worker); "
            f"it said: {text}"
        )
    return f"ManiSkill3 cannot build {task}: {text}"


def open_simulator(
    task: str,
    *,
    num_envs: int = 1,
    image_size: tuple[int, int] = (128, 128),
    sim_backend: str = "auto",
    render_backend: str = "gpu",
    render: bool = True,
):
    """ManiSkill's own (unwrapped) env of ``task`` with ``num_envs`` sub-envs.

    ``obs_mode="state_dict"`` (the suite renders its cameras only at the steps that need
    images, not at every control step), the ``pd_ee_delta_pose`` controller, every sensor
    camera at ``image_size``. ``sim_backend="auto"`` is ManiSkill's: GPU simulation for
    ``num_envs > 1``, CPU for one. ``render=False`` builds no renderer (state only).
    """
    gym, _ = import_maniskill()
    # SAPIEN's renderer logs to stderr from C++ (MS_RENDERER_LOG_LEVEL=warn shows it again), and
    # ManiSkill's logger warns about devices it falls back from: the failure is explained below
    os.environ.setdefault("MS_RENDERER_LOG_LEVEL", "off")
    quiet = logging.getLogger("mani_skill ")  # sic: ManiSkill's logger name ends with a space
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    height, width = image_size
    kwargs = dict(
        num_envs=num_envs,
        obs_mode="state_dict",
        control_mode=CONTROL_MODE,
        sensor_configs=dict(width=int(width), height=int(height)),
        sim_backend=sim_backend,
        render_backend=render_backend if render else "none",
    )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = gym.make(task, **kwargs)
    except Exception as err:
        raise SimulatorUnavailable(explain_failure(task, err)) from None
    finally:
        quiet.setLevel(level)
    return env.unwrapped


def sensor_data(simulator) -> dict:
    """``{camera: {"rgb": (N, H, W, 3), ...}}``: the sensor cameras rendered now (in any obs mode).

    ManiSkill renders them inside ``get_obs`` only in visual obs modes; its
    ``_get_obs_sensor_data`` is what those modes call, so the suite calls it at the steps
    that need images.
    """
    render = getattr(simulator, "_get_obs_sensor_data", None)
    if render is None:
        raise EnvError(
            f"this ManiSkill version's env has no _get_obs_sensor_data (the suite is written for "
            f"ManiSkill 3.0; {INSTALL_HINT})"
        )
    return render()


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return f"{type(err).__name__}: {text.splitlines()[0] if text else ''}".rstrip(": ")
