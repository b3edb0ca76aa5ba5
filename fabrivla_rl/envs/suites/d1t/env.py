"""The D1-T cube-to-tray scene as a TorchRL env with the canonical VLA keys (pure MuJoCo).

One task, ``cube_to_tray``. Keys (see :mod:`fabrivla_rl.keys`):

* ``("observation", "image", "third_person" | "wrist")``: uint8 ``(3, H, W)``, upright, on
  steps that render (the fixed third-person view and the gripper-proximal view);
* ``("observation", "state")``: the seven joint dimensions: six arm angles (rad) and the
  finger opening (m, per finger);
* ``("privileged", "observation")``: the state, the grip point, the cube's position and
  orientation, the tray's position and the obstacle's (NaN without one): 23 entries;
* ``language_instruction``, ``episode_seed``, ``step_count``, ``success``, ``executed_action``.

**Actions** are joint-position targets in normalised units: ``a ∈ [-1, 1]^7`` maps linearly
onto each arm joint's range, and the last entry onto the finger opening (−1 open, +1 closed,
as LIBERO's gripper). Out-of-box actions are clipped (what ``executed_action`` records).

**Layouts** are a pure function of ``(seed, layout variant)``: the seed places the cube
(x 0.20–0.30 m, y −0.14…−0.06 m, yaw ±30°) and the tray (x 0.20–0.30 m, y 0.08–0.14 m);
the ``obstacle`` variant adds a 5 × 5 × 14 cm block beside the cube-to-tray path (its centre
:data:`OBSTACLE_OFFSET` beyond the path's midpoint, away from the arm). **Lighting** presets
(:data:`LIGHTING`) change only the pixels. Both are *scene settings*: chosen per env at
construction, or for the next episode with :meth:`D1TEnv.request_scene` (what the
``lighting@<preset>`` and ``layout@<variant>`` run conditions do).

**Success**: the cube rests on the tray: inside its walls, on its floor, still (< 2 cm/s) and
touched by no finger. The episode then terminates.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco
import numpy as np
import torch
from tensordict import NonTensorData, TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from fabrivla_rl import keys
from fabrivla_rl.envs.cloning import restore_mjdata, snapshot_mjdata
from fabrivla_rl.envs.executor import EpisodeCounters, LeanStepping, checked_action, set_suite_specs
from fabrivla_rl.envs.rendering import LEGACY_PRESET, CameraRenderer
from fabrivla_rl.envs.rendering import render_preset as check_preset
from fabrivla_rl.envs.seeds import layout_rng
from fabrivla_rl.envs.suites.d1t.model import (
    ARM_JOINTS,
    FINGER_JOINT,
    HOME_QPOS,
    SUBSTEPS,
    joint_limits,
    load_model,
)
from fabrivla_rl.envs.suites.d1t.tasks import (
    CUBE_HALF,
    CUBE_RANGE,
    CUBE_YAW,
    DEFAULT_HORIZON,
    INSTRUCTIONS,
    LAYOUTS,
    LIGHTING,
    OBSTACLE_OFFSET,
    TASK,
    TRAY_RANGE,
)
from fabrivla_rl.errors import ConfigurationError, EnvError

STATE_DIM = ACTION_DIM = 7
PRIVILEGED_DIM = 23
CAMERAS = ("third_person", "wrist")
TRAY_FLOOR_TOP = 0.008  # m above the table
TRAY_INNER_HALF = 0.057  # m, inside the walls
REST_SPEED = 0.02  # m/s
PARKED = np.array([0.40, 0.0, -0.5])  # where the obstacle waits when the layout has none (under the table top)
_SCALAR = torch.Size([])


@dataclass(frozen=True)
class Layout:
    """Where things are in one episode."""

    cube: np.ndarray  # (x, y, z)
    cube_yaw: float
    tray: np.ndarray  # (x, y, 0)
    obstacle: np.ndarray | None  # centre of the block's base, or None

    @staticmethod
    def sample(seed: int, variant: str = "clean") -> Layout:
        if variant not in LAYOUTS:
            raise ConfigurationError(f"unknown D1-T layout '{variant}'; choose one of {', '.join(LAYOUTS)}")
        rng = layout_rng(TASK, seed)
        cube = np.array([rng.uniform(*CUBE_RANGE[0]), rng.uniform(*CUBE_RANGE[1]), CUBE_HALF])
        yaw = float(rng.uniform(-CUBE_YAW, CUBE_YAW))
        tray = np.array([rng.uniform(*TRAY_RANGE[0]), rng.uniform(*TRAY_RANGE[1]), 0.0])
        obstacle = None
        if variant == "obstacle":
            mid = (cube[:2] + tray[:2]) / 2
            path = (tray[:2] - cube[:2]) / np.linalg.norm(tray[:2] - cube[:2])
            away = np.array([path[1], -path[0]])  # perpendicular to the path ...
            away = away if away @ mid > 0 else -away  # ... on the side away from the arm's base
            obstacle = np.array([*(mid + OBSTACLE_OFFSET * away), 0.0])
        return Layout(cube, yaw, tray, obstacle)


class D1TEnv(LeanStepping, EnvBase):
    """The D1-T-like arm placing a cube on a tray, as a TorchRL env.

    Args:
        task: ``"cube_to_tray"`` (the suite's one task).
        cameras: cameras to render (empty for state-only); default both views.
        image_size: ``(height, width)`` of every frame.
        max_episode_steps: truncation horizon in control steps (10 Hz; default 150).
        render_preset: a :data:`~fabrivla_rl.envs.rendering.RENDER_PRESETS` name.
        lighting: a :data:`~fabrivla_rl.envs.suites.d1t.tasks.LIGHTING` preset (default ``day``).
        layout: ``clean`` or ``obstacle`` (default ``clean``).

    Examples:
        >>> env = D1TEnv("cube_to_tray", image_size=(64, 64), lighting="night")
        >>> td = env.reset(TensorDict({"episode_seed": 3}))
        >>> sorted(td["observation", "image"].keys()), td["observation", "state"].shape
        (['third_person', 'wrist'], torch.Size([7]))
        >>> env.request_scene(layout="obstacle")   # the next episode has the obstacle
    """

    batch_locked = True

    def __init__(
        self,
        task: str = TASK,
        *,
        cameras=CAMERAS,
        image_size: tuple[int, int] = (128, 128),
        max_episode_steps: int = DEFAULT_HORIZON,
        render_preset: str = LEGACY_PRESET,
        lighting: str = "day",
        layout: str = "clean",
    ):
        super().__init__(device="cpu", batch_size=())
        if task != TASK:
            raise ConfigurationError(f"unknown D1-T task '{task}'; the suite has '{TASK}'")
        if int(max_episode_steps) < 1:
            raise ConfigurationError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
        self.task, self.instruction = task, INSTRUCTIONS[task]
        self.max_episode_steps = int(max_episode_steps)
        self.cameras = tuple(cameras)
        self.render_preset = check_preset(render_preset).name
        self._scene_defaults = {"lighting": self._check("lighting", lighting), "layout": self._check("layout", layout)}
        self._pending: dict[str, str] = {}
        self.scene = dict(self._scene_defaults)
        self._model = load_model()
        self._data = mujoco.MjData(self._model)
        self._ids()
        self._renderer = (
            CameraRenderer(self._model, self.cameras, *image_size, preset=self.render_preset) if self.cameras else None
        )
        self._apply_lighting(self.scene["lighting"])
        self._layout: Layout | None = None
        self._next_seed = 0
        self._ep = EpisodeCounters()
        self._instruction = NonTensorData(self.instruction, batch_size=_SCALAR, device="cpu")
        self._make_specs(image_size)

    # -- model bookkeeping -------------------------------------------------------------
    def _ids(self) -> None:
        m = self._model
        self._arm_q = np.array([m.jnt_qposadr[m.joint(j).id] for j in ARM_JOINTS])
        self._finger_q = m.jnt_qposadr[m.joint(FINGER_JOINT).id]
        self._cube_q = m.jnt_qposadr[m.joint("cube").id]
        self._cube_v = m.jnt_dofadr[m.joint("cube").id]
        self._low, self._high = joint_limits(m)
        self._grip = m.site("grip").id
        self._cube_body = m.body("cube").id
        self._tray_mocap = m.body_mocapid[m.body("tray").id]
        self._obstacle_mocap = m.body_mocapid[m.body("obstacle").id]
        self._finger_geoms = {m.geom("finger_left_pad").id, m.geom("finger_right_pad").id}
        self._cube_geom = m.geom("cube").id
        self._lights = {
            name: (
                m.light(name).id,
                m.light_diffuse[m.light(name).id].copy(),
                m.light_specular[m.light(name).id].copy(),
            )
            for name in ("sun", "lamp")
        }
        self._headlight = (m.vis.headlight.ambient.copy(), m.vis.headlight.diffuse.copy())

    # -- scene settings (lighting, layout) ------------------------------------------------
    #: What :meth:`request_scene` accepts (the ``lighting@`` and ``layout@`` run conditions read it).
    SCENE_SETTINGS = {"lighting": tuple(LIGHTING), "layout": tuple(LAYOUTS)}

    @classmethod
    def _check(cls, setting: str, value: str) -> str:
        if setting not in cls.SCENE_SETTINGS:
            raise ConfigurationError(
                f"the D1-T scene has no setting '{setting}' (it has {', '.join(cls.SCENE_SETTINGS)})"
            )
        if value not in cls.SCENE_SETTINGS[setting]:
            raise ConfigurationError(
                f"unknown D1-T {setting} '{value}'; choose one of {', '.join(cls.SCENE_SETTINGS[setting])}"
            )
        return value

    def request_scene(self, **settings: str) -> None:
        """Use these scene settings for the next episode only (then the env's own come back)."""
        for setting, value in settings.items():
            self._pending[setting] = self._check(setting, value)

    def _apply_lighting(self, preset: str) -> None:
        m, spec = self._model, LIGHTING[preset]
        for name, (i, diffuse, specular) in self._lights.items():
            m.light_diffuse[i] = diffuse * spec[name]
            m.light_specular[i] = specular * spec[name]
        ambient, diffuse = self._headlight
        m.vis.headlight.ambient[:] = ambient * spec["headlight"]
        m.vis.headlight.diffuse[:] = diffuse * spec["headlight"]

    # -- specs -------------------------------------------------------------------------
    def _make_specs(self, image_size: tuple[int, int]) -> None:
        set_suite_specs(
            self, state_dim=STATE_DIM, action_dim=ACTION_DIM, privileged_dim=PRIVILEGED_DIM, image_size=image_size
        )

    # -- action and observation maps ---------------------------------------------------
    def targets(self, action: np.ndarray) -> np.ndarray:
        """Joint targets (six angles, one finger opening) of a normalised action."""
        a = np.clip(action, -1.0, 1.0)
        arm = self._low[:6] + (a[:6] + 1.0) / 2.0 * (self._high[:6] - self._low[:6])
        finger = self._high[6] * (1.0 - a[6]) / 2.0
        return np.append(arm, finger)

    def normalise(self, targets: np.ndarray) -> np.ndarray:
        """The action that commands ``targets`` (the inverse of :meth:`targets`)."""
        t = np.asarray(targets, dtype=np.float64)
        arm = 2.0 * (t[:6] - self._low[:6]) / (self._high[:6] - self._low[:6]) - 1.0
        return np.append(arm, 1.0 - 2.0 * t[6] / self._high[6])

    def _state(self) -> np.ndarray:
        d = self._data
        return np.append(d.qpos[self._arm_q], d.qpos[self._finger_q])

    def _privileged(self, state: np.ndarray) -> np.ndarray:
        d = self._data
        obstacle = d.mocap_pos[self._obstacle_mocap] if self._layout.obstacle is not None else np.full(3, np.nan)
        return np.concatenate(
            [
                state,
                d.site_xpos[self._grip],
                d.qpos[self._cube_q : self._cube_q + 7],
                d.mocap_pos[self._tray_mocap],
                obstacle,
            ]
        )

    def _success(self) -> bool:
        d = self._data
        cube, tray = d.qpos[self._cube_q : self._cube_q + 3], d.mocap_pos[self._tray_mocap]
        inside = np.all(np.abs(cube[:2] - tray[:2]) < TRAY_INNER_HALF - CUBE_HALF * 0.5)
        on_floor = cube[2] < TRAY_FLOOR_TOP + CUBE_HALF + 0.01
        still = np.linalg.norm(d.qvel[self._cube_v : self._cube_v + 3]) < REST_SPEED
        return bool(inside and on_floor and still and not self.fingers_touch_cube())

    def fingers_touch_cube(self) -> bool:
        d = self._data
        for i in range(d.ncon):
            c = d.contact[i]
            pair = {int(c.geom1), int(c.geom2)}
            if self._cube_geom in pair and pair & self._finger_geoms:
                return True
        return False

    @property
    def model(self) -> mujoco.MjModel:
        return self._model

    @property
    def data(self) -> mujoco.MjData:
        return self._data

    @property
    def layout(self) -> Layout | None:
        """The current episode's layout."""
        return self._layout

    @property
    def render_count(self) -> int:
        return 0 if self._renderer is None else self._renderer.render_count

    def _output(self, executed: np.ndarray, success: bool, truncated: bool, render: bool) -> TensorDict:
        state = self._state()
        observation = {"state": torch.from_numpy(state.astype(np.float32))}
        if render and self._renderer is not None:
            observation["image"] = TensorDict._new_unsafe(self._renderer.render(self._data), batch_size=_SCALAR)
        done = success or truncated
        flags = torch.tensor([success, done, success, truncated and not success])
        ints = torch.tensor([self._ep.seed, self._ep.t])
        return TensorDict._new_unsafe(
            {
                keys.OBSERVATION_KEY: TensorDict._new_unsafe(observation, batch_size=_SCALAR),
                keys.PRIVILEGED_KEY: TensorDict._new_unsafe(
                    {"observation": torch.from_numpy(self._privileged(state))}, batch_size=_SCALAR
                ),
                keys.INSTRUCTION_KEY: self._instruction,
                keys.EPISODE_SEED_KEY: ints[0],
                keys.STEP_COUNT_KEY: ints[1],
                keys.SUCCESS_KEY: flags[0:1],
                keys.EXECUTED_ACTION_KEY: torch.from_numpy(executed.astype(np.float32)),
                "reward": torch.tensor([float(success)]),
                "done": flags[1:2],
                "terminated": flags[2:3],
                "truncated": flags[3:4],
            },
            batch_size=_SCALAR,
        )

    # -- env API -----------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._next_seed = 0 if seed is None else int(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        seed = None if tensordict is None else tensordict.get(keys.EPISODE_SEED_KEY, None)
        if seed is None:
            seed, self._next_seed = self._next_seed, self._next_seed + 1
        seed = int(seed)
        self.scene = {**self._scene_defaults, **self._pending}
        self._pending = {}
        self._apply_lighting(self.scene["lighting"])
        self._layout = layout = Layout.sample(seed, self.scene["layout"])
        m, d = self._model, self._data
        mujoco.mj_resetData(m, d)  # an episode is a pure function of (seed, scene, actions)
        d.qpos[self._arm_q] = HOME_QPOS
        d.qpos[self._finger_q] = self._high[6]
        d.qpos[m.jnt_qposadr[m.joint("finger_right").id]] = self._high[6]
        d.qpos[self._cube_q : self._cube_q + 3] = layout.cube
        d.qpos[self._cube_q + 3 : self._cube_q + 7] = [
            np.cos(layout.cube_yaw / 2),
            0.0,
            0.0,
            np.sin(layout.cube_yaw / 2),
        ]
        d.mocap_pos[self._tray_mocap] = layout.tray
        d.mocap_pos[self._obstacle_mocap] = PARKED if layout.obstacle is None else layout.obstacle
        d.ctrl[:] = np.append(HOME_QPOS, self._high[6])
        mujoco.mj_forward(m, d)
        self._ep = EpisodeCounters(seed=seed, t=0, done=False)
        self._ep.last = (np.zeros(ACTION_DIM), False, False)
        render = True if tensordict is None else bool(tensordict.get(keys.RENDER_REQUEST_KEY, True))
        out = self._output(np.zeros(ACTION_DIM), False, False, render)
        del out["reward"]
        return out

    # -- the lean control-step protocol (fabrivla_rl.envs.executor.ControlStepEnv) --------
    def control_step(self, action) -> tuple[bool, bool]:
        """Apply one action for one control step (50 physics steps); return ``(done, success)``."""
        ep = self._ep
        executed = checked_action(self.task, action, ACTION_DIM, ep)
        self._data.ctrl[:] = self.targets(executed)
        mujoco.mj_step(self._model, self._data, nstep=SUBSTEPS)
        if not np.isfinite(self._data.qpos).all():
            raise EnvError(f"{self.task}: the simulation diverged at step {ep.t} (seed {ep.seed})")
        ep.t += 1
        success = self._success()
        truncated = ep.t >= self.max_episode_steps
        ep.done = success or truncated
        ep.last = (executed, success, truncated)
        return ep.done, success

    @property
    def last_executed_action(self) -> np.ndarray:
        return self._ep.last[0]

    def control_output(self, render: bool) -> TensorDictBase:
        executed, success, truncated = self._ep.last
        return self._output(executed, success, truncated, render or self._ep.done)

    # -- simulator cloning (fabrivla_rl.envs.cloning) -------------------------------------
    def snapshot_state(self) -> dict:
        """MuJoCo's data (whole: the mocap poses of the layout are in it) and the episode counters."""
        return {
            "data": snapshot_mjdata(self._data),
            "episode": replace(self._ep),
            "layout": self._layout,
            "scene": dict(self.scene),
        }

    def restore_state(self, state: dict) -> None:
        restore_mjdata(self._data, state["data"])
        self._ep, self._layout = replace(state["episode"]), state["layout"]
        if state["scene"] != self.scene:
            self.scene = dict(state["scene"])
            self._apply_lighting(self.scene["lighting"])

    def close(self, *, raise_if_closed: bool = True) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close(raise_if_closed=raise_if_closed)
