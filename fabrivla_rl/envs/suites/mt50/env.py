"""Meta-World MT50 tasks as TorchRL environments with the canonical VLA keys (imports ``metaworld``).

One env object runs one task. Keys (see :mod:`fabrivla_rl.keys`):

* ``("observation", "image", <camera>)``: uint8 ``(3, H, W)``, upright (see
  :mod:`fabrivla_rl.envs.rendering`); present only on steps that render.
* ``("observation", "state")``: proprioception only, the first 4 entries of
  Meta-World's observation: hand xyz and gripper opening (as LeRobot does).
* ``("privileged", "observation")``: the full 39-dim simulator observation including
  the goal; for scripted experts only.
* ``language_instruction``, ``episode_seed``, ``step_count``, ``success``,
  ``executed_action`` (the clipped action the simulator applied).

The env renders at a step (or reset) only when the input does not carry
``render_request=False``, and always on the step that ends an episode; the chunk
executor uses this to render once per decision, and the expert-state builder
(:mod:`fabrivla_rl.collectors.expert_states`) to render one frame per episode.
"""

from __future__ import annotations

import copy
import importlib.util
import pickle
from dataclasses import replace

import numpy as np
import torch
from tensordict import NonTensorData, TensorDict, TensorDictBase
from torchrl.data import Unbounded
from torchrl.envs import EnvBase

from fabrivla_rl import keys
from fabrivla_rl.envs.cloning import restore_mjdata, snapshot_mjdata
from fabrivla_rl.envs.executor import EpisodeCounters, LeanStepping, checked_action, set_suite_specs
from fabrivla_rl.envs.rendering import LEGACY_PRESET, CameraRenderer
from fabrivla_rl.envs.rendering import render_preset as check_preset
from fabrivla_rl.envs.seeds import layout_rng
from fabrivla_rl.envs.suites.mt50 import SUITE
from fabrivla_rl.errors import ConfigurationError, EnvError

#: Cameras whose MJCF frame renders the scene upside down; we rotate them by 180 degrees
#: so that every image is upright (floor at the bottom, robot base towards the viewer).
#: This matches LeRobot's handling of Meta-World's ``corner2`` camera.
ROTATE_180 = frozenset({"corner", "corner2", "corner3", "corner4"})
STATE_DIM = 4
PRIVILEGED_DIM = 39
ACTION_DIM = 4
DEFAULT_HORIZON = 400
_SCALAR = torch.Size([])
_UNKNOWN = object()


def _require_metaworld():
    if importlib.util.find_spec("metaworld") is None:
        raise ConfigurationError("Meta-World is not installed: pip install 'metaworld==3.1.1'")
    import metaworld.env_dict
    import metaworld.types

    return metaworld


def make_simulator(task: str):
    """A raw Meta-World env for ``task`` whose layout is drawn from ``env.np_random``.

    Stock MT1 freezes one of 50 pre-drawn layouts; we instead switch on Meta-World's
    seeded sampling so that seeding ``np_random`` before ``reset`` fixes the layout.
    The goal is observable in the (privileged) observation, as scripted experts need.
    """
    metaworld = _require_metaworld()
    cls = metaworld.env_dict.ALL_V3_ENVIRONMENTS[task]
    sim = cls()
    kwargs = dict(metaworld.env_dict.MT50_V3_ARGS_KWARGS[task]["kwargs"])
    kwargs.pop("task_id")
    kwargs.update(
        env_cls=cls,
        rand_vec=np.zeros(sim._random_reset_space.low.size),
        partially_observable=False,
    )
    # set_task is Meta-World's public way in; it also refreshes the cached observation
    # bounds that would otherwise clip the goal to zero.
    sim.set_task(metaworld.types.Task(env_name=task, data=pickle.dumps(kwargs)))
    sim._freeze_rand_vec = False
    sim.seeded_rand_vec = True
    return sim


#: Tasks whose object is a fixture: the body Meta-World places at reset; a displacement
#: moves it as a whole. Every other task whose object has a free joint moves through it.
FIXTURE_BODIES = {
    **dict.fromkeys(
        (
            "button-press-v3",
            "button-press-topdown-v3",
            "button-press-topdown-wall-v3",
            "button-press-wall-v3",
            "handle-press-v3",
            "handle-press-side-v3",
            "handle-pull-v3",
            "handle-pull-side-v3",
        ),
        "box",
    ),
    **dict.fromkeys(("door-open-v3", "door-close-v3", "door-lock-v3", "door-unlock-v3"), "door"),
    **dict.fromkeys(("drawer-open-v3", "drawer-close-v3"), "drawer"),
    **dict.fromkeys(("window-open-v3", "window-close-v3"), "window"),
    **dict.fromkeys(("faucet-open-v3", "faucet-close-v3"), "faucetBase"),
    "coffee-button-v3": "coffee_machine",
    "dial-turn-v3": "dial",
}
#: World positions Meta-World caches at reset from a fixture's position (the success
#: target among them); they move with the fixture so the task stays the same task.
FIXTURE_CACHES = ("_target_pos", "obj_init_pos", "window_handle_pos_init", "_handle_init_pos")


def displacement_mode(sim, task: str) -> tuple[str, int | str] | None:
    """How a displacement moves ``task``'s object: ``("fixture", body)``, ``("free", joint)`` or ``None``."""
    if task in FIXTURE_BODIES:
        return "fixture", FIXTURE_BODIES[task]
    import mujoco

    m, d = sim.model, sim.data
    obj = sim._get_pos_objects()[:3]
    free = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    for j in free:  # the object's own free joint
        if np.allclose(d.qpos[m.jnt_qposadr[j] : m.jnt_qposadr[j] + 3], obj, atol=1e-4):
            return "free", j
    nearest = int(np.linalg.norm(d.xpos - obj, axis=1).argmin())  # the object is a site of a free body
    root = nearest
    while m.body_parentid[root] != 0:
        root = m.body_parentid[root]
    owned = [j for j in free if m.jnt_bodyid[j] == root]
    return ("free", owned[0]) if owned and np.linalg.norm(d.xpos[nearest] - obj) < 0.05 else None


#: Types of Meta-World's Python-side attributes that a simulator snapshot copies.
_PLAIN = (bool, int, float, np.ndarray, np.generic, tuple, list, type(None))


def _is_view(value) -> bool:
    return isinstance(value, np.ndarray) and value.base is not None


class MetaWorldEnv(LeanStepping, EnvBase):
    """One Meta-World MT50 task (``*-v3``) as a TorchRL env.

    Args:
        task: an MT50 task name, e.g. ``"reach-v3"``.
        cameras: camera names to render (empty for state-only); default ``("corner2",)``.
        image_size: ``(height, width)`` of every camera frame.
        max_episode_steps: truncation horizon in control steps (400, as in the paper).
        render_preset: a :data:`~fabrivla_rl.envs.rendering.RENDER_PRESETS` name (shadow map,
            multisampling, offscreen buffer); ``legacy`` is Meta-World's own settings.

    The layout of an episode is a pure function of ``(task, episode_seed)``. A reset
    takes the seed from the input's ``episode_seed`` entry when present, else the next
    one of ``set_seed(s)``: ``s, s+1, ...``.

    Examples:
        >>> from fabrivla_rl.envs.suites.mt50.env import MetaWorldEnv
        >>> env = MetaWorldEnv("reach-v3", image_size=(64, 64))
        >>> td = env.reset(TensorDict({"episode_seed": 7}))
        >>> td["observation", "image", "corner2"].shape
        torch.Size([3, 64, 64])
        >>> td = env.rand_step(td)
        >>> td["next", "observation", "state"].shape
        torch.Size([4])
    """

    batch_locked = True

    def __init__(
        self,
        task: str,
        *,
        cameras: tuple[str, ...] | list[str] = ("corner2",),
        image_size: tuple[int, int] = (224, 224),
        max_episode_steps: int = DEFAULT_HORIZON,
        render_preset: str = LEGACY_PRESET,
    ):
        super().__init__(device="cpu", batch_size=())
        self.task = SUITE.check_task(task)
        self.instruction = SUITE.instructions[self.task]
        self._sim = make_simulator(self.task)
        if not 1 <= max_episode_steps <= self._sim.max_path_length:
            raise ConfigurationError(
                f"max_episode_steps must be in 1..{self._sim.max_path_length}, got {max_episode_steps}"
            )
        self.max_episode_steps = int(max_episode_steps)
        self.cameras = tuple(cameras)
        self.render_preset = check_preset(render_preset).name
        self._renderer = (
            CameraRenderer(self._sim.model, self.cameras, *image_size, rotate_180=ROTATE_180, preset=render_preset)
            if self.cameras
            else None
        )
        self._next_seed = 0
        self._ep = EpisodeCounters()
        self._displacement_mode = _UNKNOWN
        self._instruction = NonTensorData(self.instruction, batch_size=_SCALAR, device="cpu")
        self._make_specs(image_size)

    # -- specs -----------------------------------------------------------------
    def _make_specs(self, image_size: tuple[int, int]) -> None:
        # Meta-World's own Box bounds are violated by its observations: declare the
        # continuous entries unbounded and bound only what is bounded by construction.
        set_suite_specs(
            self,
            state_dim=STATE_DIM,
            action_dim=ACTION_DIM,
            privileged_dim=PRIVILEGED_DIM,
            image_size=image_size,
            reward_spec=Unbounded(shape=(1,), dtype=torch.float32),
        )

    # -- env API ---------------------------------------------------------------
    @property
    def render_count(self) -> int:
        """How many times this env has rendered its cameras (one count per render call)."""
        return 0 if self._renderer is None else self._renderer.render_count

    def _set_seed(self, seed: int | None) -> None:
        self._next_seed = 0 if seed is None else int(seed)

    def _observation(self, obs: np.ndarray, render: bool) -> TensorDict:
        observation = {keys.STATE_KEY[1]: torch.from_numpy(obs[:STATE_DIM].astype(np.float32))}
        if render and self._renderer is not None:
            observation[keys.IMAGE_KEY[1]] = TensorDict._new_unsafe(
                self._renderer.render(self._sim.data), batch_size=_SCALAR
            )
        return TensorDict._new_unsafe(observation, batch_size=_SCALAR)

    def _output(self, obs, executed, reward, success: bool, truncated: bool, render: bool) -> TensorDict:
        """Assemble one step's TensorDict.

        Runs at every control step, so it skips TensorDict's per-entry validation (every
        entry is built right here with the spec's shape and dtype) and packs the flags
        and integers into one array each.
        """
        done = success or truncated
        flags = torch.from_numpy(np.array([success, done, success, truncated]))
        ints = torch.from_numpy(np.array([self._ep.seed, self._ep.t], dtype=np.int64))
        return TensorDict._new_unsafe(
            {
                keys.OBSERVATION_KEY: self._observation(obs, render),
                keys.PRIVILEGED_KEY: TensorDict._new_unsafe({"observation": torch.from_numpy(obs)}, batch_size=_SCALAR),
                keys.INSTRUCTION_KEY: self._instruction,
                keys.EPISODE_SEED_KEY: ints[0],
                keys.STEP_COUNT_KEY: ints[1],
                keys.SUCCESS_KEY: flags[0:1],
                keys.EXECUTED_ACTION_KEY: torch.from_numpy(executed.astype(np.float32)),
                "reward": torch.from_numpy(np.array([reward], dtype=np.float32)),
                "done": flags[1:2],
                "terminated": flags[2:3],
                "truncated": flags[3:4],
            },
            batch_size=_SCALAR,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        seed = None if tensordict is None else tensordict.get(keys.EPISODE_SEED_KEY, None)
        if seed is None:
            seed, self._next_seed = self._next_seed, self._next_seed + 1
        self._ep = EpisodeCounters(seed=int(seed), t=0, done=False)
        self._sim.np_random = layout_rng(self.task, self._ep.seed)
        self._sim._did_see_sim_exception = False
        obs, _ = self._sim.reset()
        if self._displacement_mode is _UNKNOWN:  # found on a freshly reset scene, once
            self._displacement_mode = displacement_mode(self._sim, self.task)
        render = True if tensordict is None else bool(tensordict.get(keys.RENDER_REQUEST_KEY, True))
        out = self._output(obs, np.zeros(ACTION_DIM), 0.0, False, False, render=render)
        del out["reward"]
        return out

    # -- the lean control-step protocol (fabrivla_rl.envs.executor.ControlStepEnv) --
    def control_step(self, action: torch.Tensor | np.ndarray) -> tuple[bool, bool]:
        """Apply one action; return ``(done, success)`` without building a TensorDict.

        ``_step`` is exactly ``control_step`` followed by ``control_output``; the executor
        calls ``control_output`` only after the last step of a prefix.
        """
        ep = self._ep
        executed = checked_action(self.task, action, ACTION_DIM, ep)
        obs, reward, _, _, info = self._sim.step(executed)
        ep.t += 1
        success = bool(info["success"])
        truncated = ep.t >= self.max_episode_steps
        ep.done = success or truncated
        ep.last = (obs, executed, float(reward), success, truncated)
        return ep.done, success

    def displace_object(self, dx: float, dy: float) -> np.ndarray:
        """Move the task's object by ``(dx, dy)`` in the table plane now; return its new position.

        Free objects move through their joint (velocity zeroed); fixtures through their
        body position, with the positions Meta-World cached from it at reset (the success
        target among them) moved along. Which joint or body is found once, at the first
        reset (a grasped object is no longer the nearest body to itself). Raises
        :class:`EnvError` for tasks without a movable object (see :func:`displacement_mode`).
        """
        import mujoco

        sim = self._sim
        mode = self._displacement_mode
        if mode is None:
            raise EnvError(f"{self.task}: object displacement does not apply (no free or fixture object)")
        offset = np.array([dx, dy], dtype=np.float64)
        m, d = sim.model, sim.data
        if mode[0] == "free":
            adr, dof = m.jnt_qposadr[mode[1]], m.jnt_dofadr[mode[1]]
            d.qpos[adr : adr + 2] += offset
            d.qvel[dof : dof + 6] = 0.0
        else:
            m.body(mode[1]).pos[:2] += offset
            for name in FIXTURE_CACHES:
                cached = getattr(sim, name, None)
                if isinstance(cached, np.ndarray) and cached.shape[-1] == 3:
                    setattr(sim, name, cached + np.array([dx, dy, 0.0]))
        mujoco.mj_forward(m, d)
        return sim._get_pos_objects()[:3].copy()

    # -- simulator cloning (fabrivla_rl.envs.cloning) ------------------------------
    def snapshot_state(self) -> dict:
        """Everything a step reads, to return here exactly after a look-ahead (:meth:`restore_state`).

        MuJoCo's data is copied whole, derived quantities included (so the frame and the
        observation read after a restore are the ones before it); the model's body positions
        (a fixture displacement moves them); Meta-World's plain Python attributes
        (``curr_path_length``, ``_prev_obs``, ``_last_stable_obs``, the cached success
        target, ...) and its generator; and this env's episode counters.
        """
        sim = self._sim
        # arrays that view MjData memory (Meta-World keeps some, e.g. init_left_pad) stay views:
        # the data restore brings their values back, and a copy would freeze them
        plain = {k: v if _is_view(v) else copy.deepcopy(v) for k, v in sim.__dict__.items() if isinstance(v, _PLAIN)}
        rng = sim.np_random.bit_generator.state if sim.np_random is not None else None
        return {
            "data": snapshot_mjdata(sim.data),
            "body_pos": sim.model.body_pos.copy(),
            "plain": plain,
            "rng": rng,
            "names": set(sim.__dict__),
            "episode": replace(self._ep),
        }

    def restore_state(self, state: dict) -> None:
        """Return the simulator and this env to a :meth:`snapshot_state` (bit for bit)."""
        sim = self._sim
        restore_mjdata(sim.data, state["data"])
        sim.model.body_pos[...] = state["body_pos"]
        for k in set(sim.__dict__) - state["names"]:
            delattr(sim, k)  # set during the look-ahead only
        for k, v in state["plain"].items():
            setattr(sim, k, v if _is_view(v) else copy.deepcopy(v))
        if state["rng"] is not None:
            sim.np_random.bit_generator.state = state["rng"]
        self._ep = replace(state["episode"])

    @property
    def last_executed_action(self) -> np.ndarray:
        """The clipped action the simulator applied at the last control step."""
        return self._ep.last[1]

    def control_output(self, render: bool) -> TensorDictBase:
        """The TensorDict of the last control step (rendering if asked or if it ended the episode)."""
        obs, executed, reward, success, truncated = self._ep.last
        return self._output(obs, executed, reward, success, truncated, render or self._ep.done)

    def close(self, *, raise_if_closed: bool = True) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._sim.close()
        super().close(raise_if_closed=raise_if_closed)
