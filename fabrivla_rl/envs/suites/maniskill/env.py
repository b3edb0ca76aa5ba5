"""ManiSkill3 tasks as TorchRL envs with the canonical VLA keys: one env, or many sub-envs in one object.

``ManiSkillEnv(task)`` is the suite's env (the env contract of :mod:`fabrivla_rl.envs.suite`:
unbatched, the lean control-step protocol), for the single, batched, per-env and Ray
backends: one simulator per process. ``ManiSkillEnv(task, num_envs=N)`` is one TorchRL env
of batch size ``(N,)`` over ManiSkill's GPU simulation of ``N`` sub-envs: every key has a
leading ``N`` (the mapping in :mod:`.mapping` works on whole batches, no per-env loop),
partial resets (TorchRL's ``"_reset"`` mask) reset only the masked sub-envs, each with its
own ``episode_seed``. It also implements the batched control-step protocol that the
``vectorized`` collector backend drives (:class:`~fabrivla_rl.collectors.vectorized.VectorControlEnv`).

Keys: ``("observation", "state")`` (8: TCP position, axis-angle, finger joints),
``("observation", "image", <camera>)`` (uint8 ``(3, H, W)``, on steps that render),
``("privileged", "observation")`` (ManiSkill's state dict flattened, task-dependent width),
``language_instruction``, ``episode_seed``, ``step_count``, ``success``, ``executed_action``.

**Layouts**: ``episode_seed`` is ManiSkill's episode seed. A sub-env is reset on its own,
with that seed first in the seed list (ManiSkill seeds torch from the first entry and its
batched RNG from the sub-env's own), so a layout depends on (task, seed, simulation device),
not on the slot or on the other sub-envs. ManiSkill's CPU and GPU simulations draw from
different generators, so the same seed may give different layouts on the two.

**Render presets** (MuJoCo lighting) do not apply: ManiSkill renders with its own shader.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import NonTensorData, NonTensorStack, TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, NonTensor, Unbounded
from torchrl.envs import EnvBase

from fabrivla_rl import keys
from fabrivla_rl.envs.executor import LeanStepping
from fabrivla_rl.envs.suites.maniskill.mapping import (
    ACTION_DIM,
    STATE_DIM,
    camera_images,
    canonical_state,
    clip_action,
    episode_flags,
    privileged_observation,
    to_maniskill_action,
)
from fabrivla_rl.envs.suites.maniskill.simulator import open_simulator, sensor_data
from fabrivla_rl.envs.suites.maniskill.tasks import CAMERAS, DEFAULT_HORIZON, INSTRUCTIONS
from fabrivla_rl.errors import ConfigurationError, EnvError


class ManiSkillEnv(LeanStepping, EnvBase):
    """One ManiSkill3 tabletop task (Franka Panda, end-effector delta pose) as a TorchRL env.

    Args:
        task: a task of the suite (``PickCube-v1``, ...).
        num_envs: ``None`` (default): an unbatched env over one sub-env (CPU simulation unless
            ``sim_backend`` says otherwise); ``N``: batch size ``(N,)`` over ``N`` GPU-simulated sub-envs.
        cameras: sensor cameras to render (empty: state only, no renderer is built).
        image_size: ``(height, width)`` of every camera.
        max_episode_steps: truncation horizon in control steps (20 Hz; default 100).
        render_preset: accepted for the env contract; ManiSkill's shader renders.
        sim_backend, render_backend: ManiSkill's (``"auto"``: GPU simulation for ``N > 1``).
        simulator: an open ManiSkill env (``mani_skill.envs.sapien_env.BaseEnv``, or an object with
            its ``reset``/``step``/``num_envs`` API) to wrap instead of opening one.

    Examples:
        >>> env = ManiSkillEnv("PickCube-v1", num_envs=64, image_size=(112, 112))   # a CUDA machine
        >>> td = env.reset(TensorDict({"episode_seed": torch.arange(64)}, batch_size=[64]))
        >>> td["observation", "image", "base_camera"].shape, td["observation", "state"].shape
        (torch.Size([64, 3, 112, 112]), torch.Size([64, 8]))
        >>> td["action"] = torch.zeros(64, 7)
        >>> env.step(td)["next", "success"].shape
        torch.Size([64, 1])
    """

    batch_locked = True

    def __init__(
        self,
        task: str,
        *,
        num_envs: int | None = None,
        cameras=CAMERAS,
        image_size: tuple[int, int] = (128, 128),
        max_episode_steps: int = DEFAULT_HORIZON,
        render_preset: str | None = None,
        sim_backend: str = "auto",
        render_backend: str = "gpu",
        simulator=None,
    ):
        if task not in INSTRUCTIONS:
            raise ConfigurationError(f"unknown ManiSkill3 task '{task}'; the suite has {', '.join(INSTRUCTIONS)}")
        if num_envs is not None and int(num_envs) < 1:
            raise ConfigurationError(f"num_envs must be >= 1 (or None for an unbatched env), got {num_envs}")
        if int(max_episode_steps) < 1:
            raise ConfigurationError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
        self.batched = num_envs is not None
        n = int(num_envs) if self.batched else 1
        super().__init__(device="cpu", batch_size=(n,) if self.batched else ())
        self.task, self.instruction = task, INSTRUCTIONS[task]
        self.num_envs, self.cameras, self.image_size = n, tuple(cameras), tuple(image_size)
        self.max_episode_steps = int(max_episode_steps)
        self.render_preset = render_preset
        if simulator is None:
            simulator = open_simulator(
                task,
                num_envs=n,
                image_size=self.image_size,
                sim_backend=sim_backend,
                render_backend=render_backend,
                render=bool(self.cameras),
            )
        if int(simulator.num_envs) != n:
            raise ConfigurationError(f"the simulator runs {simulator.num_envs} sub-envs, not {n}")
        self._sim = simulator
        self._sim_device = torch.device(getattr(simulator, "device", "cpu"))
        self._seeds = torch.zeros(n, dtype=torch.int64)
        self._steps = torch.zeros(n, dtype=torch.int64)
        self._flags = torch.zeros(3, n, dtype=torch.bool)  # success, terminated, truncated
        self._executed = torch.zeros(n, ACTION_DIM)
        self._reward = torch.zeros(n)  # on the simulation device: moved once per output, not per control step
        self._next_seed = 0
        self._instructions = NonTensorStack(*(NonTensorData(self.instruction, device="cpu") for _ in range(n)))
        self._obs, _ = simulator.reset(seed=list(range(n)))
        self._make_specs(privileged_observation(self._obs).shape[-1])

    @property
    def simulator(self):
        """ManiSkill's own (unwrapped) env beneath, for what the canonical keys leave out."""
        return self._sim

    # -- specs -------------------------------------------------------------------------
    def _make_specs(self, privileged_dim: int) -> None:
        h, w = self.image_size
        observation = Composite(state=Unbounded(shape=(STATE_DIM,), dtype=torch.float32))
        if self.cameras:
            observation["image"] = Composite(
                {c: Bounded(0, 255, shape=(3, h, w), dtype=torch.uint8) for c in self.cameras}
            )
        flag = Categorical(2, shape=(1,), dtype=torch.bool)
        spec = Composite(
            {
                keys.OBSERVATION_KEY: observation,
                keys.PRIVILEGED_KEY: Composite(observation=Unbounded(shape=(privileged_dim,), dtype=torch.float32)),
                keys.INSTRUCTION_KEY: NonTensor(shape=(), example_data=self.instruction),
                keys.STEP_COUNT_KEY: Bounded(0, self.max_episode_steps, shape=(), dtype=torch.int64),
                keys.SUCCESS_KEY: flag.clone(),
                keys.EXECUTED_ACTION_KEY: Bounded(-1.0, 1.0, shape=(ACTION_DIM,), dtype=torch.float32),
            }
        )
        state = Composite({keys.EPISODE_SEED_KEY: Unbounded(shape=(), dtype=torch.int64)})
        action = Bounded(-1.0, 1.0, shape=(ACTION_DIM,), dtype=torch.float32)
        done = Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone())
        reward = Unbounded(shape=(1,), dtype=torch.float32)
        if self.batched:
            spec, state, action, done, reward = (
                s.expand(self.num_envs, *s.shape) for s in (spec, state, action, done, reward)
            )
        self.observation_spec = spec
        self.full_state_spec = state
        self.action_spec = action
        self.full_done_spec = done
        self.reward_spec = reward

    # -- resets -----------------------------------------------------------------------
    def reset_slots(self, slots, seeds) -> None:
        """Reset the sub-envs ``slots`` to the layouts of ``seeds`` (one ManiSkill partial reset each)."""
        for slot, seed in zip(slots, seeds):
            slot, seed = int(slot), int(seed)
            seed_list = self._seeds.tolist()
            seed_list[slot] = seed_list[0] = seed  # torch is seeded from the first entry (see the module docstring)
            env_idx = torch.tensor([slot], device=self._sim_device)
            self._obs, _ = self._sim.reset(seed=seed_list, options={"env_idx": env_idx})
            self._seeds[slot] = seed
        slots = torch.as_tensor(list(slots), dtype=torch.int64)
        self._steps[slots] = 0
        self._flags[:, slots] = False
        self._executed[slots] = 0.0
        self._reward[slots] = 0.0

    def _set_seed(self, seed: int | None) -> None:
        self._next_seed = 0 if seed is None else int(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n = self.num_envs
        mask = None if tensordict is None else tensordict.get("_reset", None)
        slots = list(range(n)) if mask is None else mask.reshape(n).nonzero().flatten().tolist()
        seeds = None if tensordict is None else tensordict.get(keys.EPISODE_SEED_KEY, None)
        if seeds is None:
            seeds = torch.arange(self._next_seed, self._next_seed + n)
            self._next_seed += len(slots)
        seeds = torch.as_tensor(seeds).reshape(-1).expand(n)
        self.reset_slots(slots, seeds[slots].tolist())
        render = True if tensordict is None else bool(tensordict.get(keys.RENDER_REQUEST_KEY, True))
        out = self.control_output(render=render)
        del out["reward"]
        return out

    # -- the control-step protocol (lean, and batched for the vectorized backend) -------
    def control_step(self, action):
        """One control step of every sub-env; ``(done, success)``: bools, or ``(N,)`` tensors when batched."""
        action = torch.as_tensor(np.asarray(action) if not isinstance(action, torch.Tensor) else action)
        if not self.batched:
            if bool(self._flags[1:, 0].any()):
                raise EnvError(f"{self.task}: step after the episode ended; reset first")
            action = action.reshape(1, -1)
        elif action.shape[:1] != (self.num_envs,):
            raise EnvError(
                f"{self.task}: expected actions of shape ({self.num_envs}, {ACTION_DIM}), got {tuple(action.shape)}"
            )
        executed = clip_action(action.detach().cpu())
        obs, reward, _, _, info = self._sim.step(to_maniskill_action(executed).to(self._sim_device))
        self._obs, self._executed = obs, executed
        self._steps += 1
        self._reward = torch.as_tensor(reward)
        self._flags = torch.stack(episode_flags(info, self._steps, self.max_episode_steps))
        done, success = self._flags[1] | self._flags[2], self._flags[0]
        return (done, success) if self.batched else (bool(done[0]), bool(success[0]))

    @property
    def last_executed_action(self):
        """The clipped canonical action(s) of the last step: ``(7,)`` numpy, or ``(N, 7)`` when batched."""
        return self._executed if self.batched else self._executed[0].numpy()

    def control_output(self, render: bool) -> TensorDictBase:
        """The output of the last control step (rendered if ``render``, or, unbatched, when the episode ended)."""
        success, terminated, truncated = self._flags[:, :, None]
        done = terminated | truncated
        observation = {"state": canonical_state(self._obs, self.task).cpu()}
        if self.cameras and (render or (not self.batched and bool(done.any()))):
            observation["image"] = {
                c: img.cpu() for c, img in camera_images(sensor_data(self._sim), self.cameras, self.task).items()
            }
        td = TensorDict(
            {
                keys.OBSERVATION_KEY: observation,
                keys.PRIVILEGED_KEY: {"observation": privileged_observation(self._obs).cpu()},
                keys.EPISODE_SEED_KEY: self._seeds.clone(),
                keys.STEP_COUNT_KEY: self._steps.clone(),
                keys.SUCCESS_KEY: success,
                keys.EXECUTED_ACTION_KEY: self._executed.clone(),
                "reward": self._reward.reshape(self.num_envs, 1).float().cpu(),
                "done": done,
                "terminated": terminated,
                "truncated": truncated,
            },
            batch_size=(self.num_envs,),
        )
        if not self.batched:
            td = td[0]
            td.set(keys.INSTRUCTION_KEY, NonTensorData(self.instruction, batch_size=(), device="cpu"))
        else:
            td.set(keys.INSTRUCTION_KEY, self._instructions)
        return td

    def close(self, *, raise_if_closed: bool = True) -> None:
        sim, self._sim = getattr(self, "_sim", None), None
        if sim is not None and hasattr(sim, "close"):
            sim.close()
        super().close(raise_if_closed=raise_if_closed)
