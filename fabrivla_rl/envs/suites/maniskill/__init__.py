"""ManiSkill3 tabletop tasks as a fourth suite (optional extra ``fabrivla_rl[maniskill]``).

Everything that names ManiSkill lives in this folder: the task table (:mod:`.tasks`), the
key mapping between ManiSkill's batched observations and the canonical keys
(:mod:`.mapping`, pure torch), the simulator opener with its one-line errors
(:mod:`.simulator`, the only module that imports ``mani_skill``) and the env
(:mod:`.env`): an unbatched TorchRL env for the per-process backends, or one env object
over ``num_envs`` of ManiSkill's GPU-batched sub-envs for the ``vectorized`` collector
backend. Layouts are ManiSkill's own episode seeds, from the standard seed split table.

Examples:
    >>> from fabrivla_rl.envs import get_suite
    >>> suite = get_suite("maniskill")            # imports no simulator
    >>> suite.embodiment.action_dim, suite.groups["insertion"]
    (7, ('PegInsertionSide-v1',))
"""

from fabrivla_rl.envs.seeds import SPLITS
from fabrivla_rl.envs.suite import Embodiment, Layouts, Suite
from fabrivla_rl.envs.suites.maniskill.tasks import CAMERAS, DEFAULT_HORIZON, GROUPS, INSTRUCTIONS, TASKS

#: The Franka Panda under ManiSkill's end-effector delta-pose controller, with LIBERO's action
#: and state conventions (delta position, delta axis-angle, gripper +1 closed; state: TCP
#: position, axis-angle, two finger joints), hence LIBERO's head embodiment 2.
PANDA = Embodiment(
    "franka-panda (ManiSkill3)", action_dim=7, state_dim=8, n_exec=5, horizon=DEFAULT_HORIZON, control_hz=20
)

SUITE = Suite(
    name="maniskill",
    description="ManiSkill3",
    tasks=tuple(TASKS),
    groups={group: tuple(t for t, (g, _) in TASKS.items() if g == group) for group in GROUPS},
    instructions=INSTRUCTIONS,
    embodiment=PANDA,
    layouts=Layouts("sampled", SPLITS),
    cameras=CAMERAS,
    env="fabrivla_rl.envs.suites.maniskill.env:ManiSkillEnv",
    vector_env="fabrivla_rl.envs.suites.maniskill.env:ManiSkillEnv",
    group_average="mean of the task-group success rates",
)

__all__ = ["PANDA", "SUITE"]
