"""A second suite defined in the tests, not in the library: a point mass reaching a goal.

Pure Python (no simulator), two tasks, a fixed list of initial states per task (as LIBERO
ships them), a camera that draws the mass and the goal. Its env deliberately implements
neither ``executed_action`` nor the lean control-step protocol, so the pipeline must take
its general path and the executed-action adapter. Also here: a run condition defined
outside the library (``tests.toy_suite:scaled@<factor>``).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import NonTensorData, TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, NonTensor, Unbounded
from torchrl.envs import EnvBase, Transform

from fabrivla_rl import keys
from fabrivla_rl.envs import Embodiment, Layouts, Suite
from fabrivla_rl.envs.cloning import Stateless
from fabrivla_rl.envs.seeds import SeedRange
from fabrivla_rl.policies.fabrivla.config import register_embodiment

REFERENCE = "tests.toy_suite:SUITE"
TASKS = ("reach-left", "reach-right")
N_STATES = 40
STEP = 0.05  # distance per unit action
TOLERANCE = 0.05


def _initial_states(task: str) -> np.ndarray:
    """``(N_STATES, 4)``: start xy and goal xy; goals on the task's side of the plane."""
    rng = np.random.default_rng(TASKS.index(task))
    start = rng.uniform(-0.3, 0.3, (N_STATES, 2))
    goal = np.stack(
        [rng.uniform(0.4, 0.8, N_STATES) * (-1 if task == "reach-left" else 1), rng.uniform(-0.5, 0.5, N_STATES)],
        axis=1,
    )
    return np.concatenate([start, goal], axis=1).astype(np.float32)


INITIAL_STATES = {task: _initial_states(task) for task in TASKS}


class PointMassEnv(EnvBase):
    """One toy task: move a point mass to the goal; ``episode_seed`` indexes the fixed initial states."""

    batch_locked = True

    def __init__(
        self,
        task: str,
        *,
        cameras=("top",),
        image_size=(16, 16),
        max_episode_steps: int = 40,
        render_preset: str = "legacy",
    ):
        # render_preset is part of the env contract; frames drawn by hand have no settings to apply
        super().__init__(device="cpu", batch_size=())
        self.task, self.cameras, self.size = task, tuple(cameras), tuple(image_size)
        self.max_episode_steps = max_episode_steps
        obs = Composite(state=Unbounded(shape=(2,), dtype=torch.float32))
        if self.cameras:
            obs["image"] = Composite(
                {c: Bounded(0, 255, shape=(3, *self.size), dtype=torch.uint8) for c in self.cameras}
            )
        self.observation_spec = Composite(
            {
                keys.OBSERVATION_KEY: obs,
                keys.PRIVILEGED_KEY: Composite(observation=Unbounded(shape=(4,), dtype=torch.float32)),
                keys.INSTRUCTION_KEY: NonTensor(shape=(), example_data=SUITE.instructions[task]),
                keys.STEP_COUNT_KEY: Bounded(0, max_episode_steps, shape=(), dtype=torch.int64),
                keys.SUCCESS_KEY: Categorical(2, shape=(1,), dtype=torch.bool),
            }
        )
        self.full_state_spec = Composite({keys.EPISODE_SEED_KEY: Unbounded(shape=(), dtype=torch.int64)})
        self.action_spec = Bounded(-1.0, 1.0, shape=(2,), dtype=torch.float32)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        self.full_done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool),
        )
        self._pos = self._goal = np.zeros(2, np.float32)
        self._seed, self._t = 0, 0

    def _set_seed(self, seed):
        pass

    def _image(self) -> torch.Tensor:
        h, w = self.size
        img = np.zeros((3, h, w), np.uint8)
        for channel, (x, y) in ((1, self._goal), (0, self._pos)):
            col = int(np.clip((x + 1) / 2 * (w - 1), 0, w - 1))
            row = int(np.clip((1 - y) / 2 * (h - 1), 0, h - 1))
            img[channel, max(0, row - 1) : row + 2, max(0, col - 1) : col + 2] = 255
        return torch.from_numpy(img)

    def _out(self, success: bool, truncated: bool, render: bool) -> TensorDict:
        observation = {"state": torch.from_numpy(self._pos.copy())}
        if render and self.cameras:
            observation["image"] = {c: self._image() for c in self.cameras}
        done = success or truncated
        return TensorDict(
            {
                keys.OBSERVATION_KEY: observation,
                keys.PRIVILEGED_KEY: {"observation": torch.from_numpy(np.concatenate([self._pos, self._goal]))},
                keys.INSTRUCTION_KEY: NonTensorData(SUITE.instructions[self.task]),
                keys.EPISODE_SEED_KEY: torch.tensor(self._seed),
                keys.STEP_COUNT_KEY: torch.tensor(self._t),
                keys.SUCCESS_KEY: torch.tensor([success]),
                "reward": torch.tensor([-float(np.linalg.norm(self._goal - self._pos))]),
                "done": torch.tensor([done]),
                "terminated": torch.tensor([success]),
                "truncated": torch.tensor([truncated]),
            },
            batch_size=(),
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        seed = 0 if tensordict is None else int(tensordict.get(keys.EPISODE_SEED_KEY, 0))
        state = INITIAL_STATES[self.task][seed]
        self._seed, self._t = seed, 0
        self._pos, self._goal = state[:2].copy(), state[2:].copy()
        render = True if tensordict is None else bool(tensordict.get(keys.RENDER_REQUEST_KEY, True))
        out = self._out(False, False, render=render)
        del out["reward"]
        return out

    # simulator cloning (fabrivla_rl.envs.cloning): the whole state is four numbers and two counters
    def snapshot_state(self):
        return self._pos.copy(), self._goal.copy(), self._seed, self._t

    def restore_state(self, state) -> None:
        pos, goal, self._seed, self._t = state
        self._pos, self._goal = pos.copy(), goal.copy()

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = np.clip(tensordict.get(keys.ACTION_KEY).numpy(), -1, 1)
        self._pos = (self._pos + STEP * action).astype(np.float32)
        self._t += 1
        success = bool(np.linalg.norm(self._goal - self._pos) < TOLERANCE)
        truncated = self._t >= self.max_episode_steps
        render = bool(tensordict.get(keys.RENDER_REQUEST_KEY, True)) or success or truncated
        return self._out(success, truncated and not success, render)


class GoToGoal:
    """The toy suite's scripted expert: head for the goal at full speed (privileged observation)."""

    def __init__(self, task: str):
        self.task = task

    def act(self, privileged: np.ndarray) -> np.ndarray:
        pos, goal = privileged[:2], privileged[2:]
        return np.clip((goal - pos) / STEP, -1, 1).astype(np.float32)


class ScaleAction(Stateless, Transform):
    """A control-step transform: the env receives ``factor`` times the commanded action."""

    def __init__(self, factor: float):
        super().__init__(in_keys_inv=[keys.ACTION_KEY], out_keys_inv=[keys.ACTION_KEY])
        self.factor = factor

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        return action * self.factor


def scaled(argument: str | None):
    """The condition ``tests.toy_suite:scaled@<factor>``."""
    return [ScaleAction(float(argument))], []


# the toy robot borrows the D1-T's slot of the FabriVLA head (any new robot registers one)
register_embodiment("point mass", 1)

SUITE = Suite(
    name="toy",
    description="toy point mass",
    tasks=TASKS,
    groups={"left": ("reach-left",), "right": ("reach-right",)},
    instructions={"reach-left": "reach the goal on the left", "reach-right": "reach the goal on the right"},
    embodiment=Embodiment("point mass", action_dim=2, state_dim=2, n_exec=4, horizon=40),
    layouts=Layouts(
        "fixed",
        {
            name: SeedRange(name, a, b)
            for name, a, b in (
                ("train", 0, 10),
                ("dev", 10, 14),
                ("scale_fit", 14, 24),
                ("calibration", 24, 32),
                ("test", 32, 36),
                ("eval", 36, 40),
            )
        },
        count=N_STATES,
    ),
    cameras=("top",),
    env="tests.toy_suite:PointMassEnv",
    expert="tests.toy_suite:GoToGoal",
)
