"""LIBERO on a Franka Panda: the benchmark's four evaluation suites and authored safety tasks.

Everything that names LIBERO lives in this folder: the task tables (:mod:`.tasks`, no
simulator), the env (:mod:`.env`, imports ``libero`` and ``robosuite`` from the optional
``fabrivla_rl[libero]`` extra), the constraint monitor (:mod:`.monitor`), the scripted
expert of the safety tasks (:mod:`.expert`), their BDDL scenes (``bddl/``) and initial
states (``init_states/``, drawn by :mod:`.initial_states`).

Layouts are fixed: ``episode_seed`` indexes a task's list of initial states (LIBERO's 50
for the official tasks, all in the ``eval`` split; 100 per safety task, split below so
that demonstrations, JCAC's fit and calibration, the study's development run and its
confirmation run never share a state).
"""

from fabrivla_rl.envs.seeds import SeedRange
from fabrivla_rl.envs.suite import Embodiment, Layouts, Suite
from fabrivla_rl.envs.suites.libero.tasks import (
    EPISODE_LIMITS,
    OFFICIAL_STATES,
    OFFICIAL_SUITES,
    OFFICIAL_TASKS,
    SAFETY_STATES,
    SAFETY_TASKS,
)

#: The Franka Panda with robosuite's operational-space controller: 7 action entries (a
#: delta position and a delta axis-angle, each in [-1, 1] of 5 cm / 0.5 rad, and the
#: gripper, -1 open, +1 closed); head embodiment 2 (0: Meta-World's Sawyer, 1: the D1-T).
FRANKA = Embodiment(
    "franka-panda", action_dim=7, state_dim=8, n_exec=5, horizon=EPISODE_LIMITS["libero_10"], control_hz=20
)
CAMERAS = ("agentview", "robot0_eye_in_hand")

LIBERO = Suite(
    name="libero",
    description="LIBERO",
    tasks=tuple(OFFICIAL_TASKS),
    groups={g: tuple(t.name for t in OFFICIAL_TASKS.values() if t.group == g) for g in OFFICIAL_SUITES},
    instructions={t.name: t.instruction for t in OFFICIAL_TASKS.values()},
    embodiment=FRANKA,
    layouts=Layouts("fixed", {"eval": SeedRange("eval", 0, OFFICIAL_STATES)}, count=OFFICIAL_STATES),
    cameras=CAMERAS,
    env="fabrivla_rl.envs.suites.libero.env:LiberoSuiteEnv",
    group_average="mean of the four suite success rates",
)

SAFETY_SPLITS = {
    "train": SeedRange("train", 0, 30),
    "scale_fit": SeedRange("scale_fit", 30, 45),
    "calibration": SeedRange("calibration", 45, 60),
    "dev": SeedRange("dev", 60, 70),
    "test": SeedRange("test", 70, SAFETY_STATES),
}
LIBERO_SAFETY = Suite(
    name="libero-safety",
    description="LIBERO-Safety-style",
    tasks=tuple(SAFETY_TASKS),
    groups={"safety": tuple(SAFETY_TASKS)},
    instructions={t.name: t.instruction for t in SAFETY_TASKS.values()},
    embodiment=Embodiment(
        "franka-panda", action_dim=7, state_dim=8, n_exec=5, horizon=EPISODE_LIMITS["libero_safety"], control_hz=20
    ),
    layouts=Layouts("fixed", SAFETY_SPLITS, count=SAFETY_STATES),
    cameras=CAMERAS,
    env="fabrivla_rl.envs.suites.libero.env:LiberoSuiteEnv",
    expert="fabrivla_rl.envs.suites.libero.expert:PickPlaceExpert",
    group_average="success rate over the safety tasks",
)

__all__ = ["LIBERO", "LIBERO_SAFETY"]
