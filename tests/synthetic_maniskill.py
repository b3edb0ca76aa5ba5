"""A synthetic stand-in for ManiSkill3's batched simulator, for machines where SAPIEN cannot run.

SAPIEN needs a Vulkan device that this CPU machine lacks, so the ManiSkill suite's own code
(key mapping, batching, partial resets, the vectorized backend) is tested against this
class: ManiSkill 3's ``BaseEnv`` API (``num_envs``, ``device``, ``reset(seed, options)``,
``step``, ``_get_obs_sensor_data``) with the shapes it documents for ``obs_mode="state_dict"``
and a Panda, and its seeding rule (torch seeded from the seed list's first entry; the
reset sub-envs draw their rows in order). The dynamics are a toy: the TCP moves by the
delta position, the goal is reached within 2.5 cm. It is not a simulator of anything.

``SUITE`` is the ManiSkill suite with its env classes swapped for ones that wrap this
stand-in, plus a scripted expert (head for the goal), so that plans, collectors and
policies run on it unchanged.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from fabrivla_rl.envs.suites.maniskill import SUITE as MANISKILL
from fabrivla_rl.envs.suites.maniskill.env import ManiSkillEnv

REFERENCE = "tests.synthetic_maniskill:SUITE"
GOAL_TOLERANCE = 0.025  # m, PickCube's goal_thresh
TCP_DOWN = (0.0, 1.0, 0.0, 0.0)  # w, x, y, z: the gripper pointing down
TCP, GOAL = slice(18, 21), slice(25, 28)  # in the flattened privileged observation (qpos 9, qvel 9, tcp_pose 7, goal 3)


class SyntheticManiSkill:
    """ManiSkill 3's batched env API over toy dynamics (see the module docstring)."""

    def __init__(self, num_envs: int = 1, image_size=(16, 16), fail_at_step: int | None = None):
        n = self.num_envs = int(num_envs)
        self.device = torch.device("cpu")
        self.size = tuple(image_size)
        self.tcp = torch.zeros(n, 3)
        self.goal = torch.zeros(n, 3)
        self.fingers = torch.full((n, 2), 0.04)
        self.elapsed = torch.zeros(n, dtype=torch.int32)
        self.reset_calls: list[tuple[list[int], list[int]]] = []
        self.steps = 0
        self.fail_at_step = fail_at_step
        self.closed = False

    # -- ManiSkill's API ---------------------------------------------------------------
    def reset(self, seed=None, options=None):
        options = options or {}
        env_idx = torch.as_tensor(options.get("env_idx", torch.arange(self.num_envs))).long()
        seeds = [0] if seed is None else (list(seed) if np.iterable(seed) else [int(seed)])
        self.reset_calls.append(([int(s) for s in seeds], env_idx.tolist()))
        # ManiSkill: torch.manual_seed(episode_seed[0]), then the task draws (b, ...) rows
        g = torch.Generator().manual_seed(int(seeds[0]))
        b = len(env_idx)
        self.tcp[env_idx] = torch.tensor([0.0, 0.0, 0.2]) + 0.02 * (torch.rand(b, 3, generator=g) - 0.5)
        self.goal[env_idx] = torch.rand(b, 3, generator=g) * torch.tensor([0.2, 0.2, 0.1]) + torch.tensor(
            [-0.1, -0.1, 0.05]
        )
        self.fingers[env_idx] = 0.04
        self.elapsed[env_idx] = 0
        return self._obs(), {"reconfigure": False}

    def step(self, action: torch.Tensor):
        self.steps += 1
        if self.fail_at_step is not None and self.steps >= self.fail_at_step:
            raise RuntimeError("PhysX GPU error: simulated failure")
        action = torch.as_tensor(action).reshape(self.num_envs, 7).clamp(-1, 1)
        self.tcp += 0.05 * action[:, :3]
        self.fingers = torch.where(action[:, 6:7] > 0, 0.04, 0.0).expand(-1, 2).clone()  # ManiSkill: +1 open
        self.elapsed += 1
        distance = (self.tcp - self.goal).norm(dim=1)
        success = distance < GOAL_TOLERANCE
        return (
            self._obs(),
            -distance,
            success.clone(),
            torch.zeros(self.num_envs, dtype=torch.bool),
            {"success": success, "elapsed_steps": self.elapsed.clone()},
        )

    def _get_obs_sensor_data(self):
        n, (h, w) = self.num_envs, self.size
        rgb = torch.zeros(n, h, w, 3, dtype=torch.uint8)
        for channel, xy in ((0, self.tcp[:, :2]), (1, self.goal[:, :2])):
            col = ((xy[:, 0] + 0.2) / 0.4 * (w - 1)).round().long().clamp(0, w - 1)
            row = ((0.2 - xy[:, 1]) / 0.4 * (h - 1)).round().long().clamp(0, h - 1)
            rgb[torch.arange(n), row, col, channel] = 255
        return {"base_camera": {"rgb": rgb, "depth": torch.zeros(n, h, w, 1, dtype=torch.int16)}}

    def close(self):
        self.closed = True

    # -- the documented observation layout (state_dict) --------------------------------
    def _obs(self) -> dict:
        n = self.num_envs
        qpos = torch.cat([torch.zeros(n, 7), self.fingers], dim=1)
        tcp_pose = torch.cat([self.tcp, torch.tensor(TCP_DOWN).expand(n, 4)], dim=1)
        return {
            "agent": {"qpos": qpos, "qvel": torch.zeros(n, 9)},
            "extra": {
                "tcp_pose": tcp_pose,
                "goal_pos": self.goal.clone(),
                "is_grasped": torch.zeros(n, dtype=torch.bool),
            },
        }


class SyntheticManiSkillEnv(ManiSkillEnv):
    """The suite's env class over :class:`SyntheticManiSkill` (unbatched, or ``num_envs`` sub-envs)."""

    def __init__(self, task: str, *, num_envs: int | None = None, image_size=(16, 16), **kwargs):
        sim = SyntheticManiSkill(1 if num_envs is None else num_envs, image_size)
        super().__init__(task, num_envs=num_envs, image_size=image_size, simulator=sim, **kwargs)


class GoToGoal:
    """A scripted expert for the stand-in: move the TCP to the goal (privileged observation)."""

    def __init__(self, task: str):
        self.task = task

    def act(self, privileged: np.ndarray) -> np.ndarray:
        action = np.zeros(7, np.float32)
        action[:3] = np.clip((privileged[GOAL] - privileged[TCP]) / 0.05, -1, 1)
        return action


SUITE = replace(
    MANISKILL,
    env="tests.synthetic_maniskill:SyntheticManiSkillEnv",
    vector_env="tests.synthetic_maniskill:SyntheticManiSkillEnv",
    expert="tests.synthetic_maniskill:GoToGoal",
)
