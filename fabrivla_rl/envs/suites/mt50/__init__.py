"""Meta-World MT50: 50 tabletop tasks of a Sawyer arm in four difficulty tiers.

Everything that names Meta-World lives in this folder: the task table and tiers
(:mod:`.tasks`), the env (:mod:`.env`, imports ``metaworld``) and the scripted experts
(:mod:`.expert`). Layouts are sampled: a pure function of (task, seed), with the
standard seed split table :data:`fabrivla_rl.envs.seeds.SPLITS`.
"""

from fabrivla_rl.envs.seeds import SPLITS
from fabrivla_rl.envs.suite import Embodiment, Layouts, Suite
from fabrivla_rl.envs.suites.mt50.tasks import INSTRUCTIONS, MT10, PAPER_TABLE1, TASKS, TIERS

SUITE = Suite(
    name="mt50",
    description="Meta-World MT50",
    tasks=TASKS,
    groups=TIERS,
    instructions=INSTRUCTIONS,
    embodiment=Embodiment("sawyer", action_dim=4, state_dim=4, n_exec=5, horizon=400, control_hz=80),
    layouts=Layouts("sampled", SPLITS),
    cameras=("corner2",),
    env="fabrivla_rl.envs.suites.mt50.env:MetaWorldEnv",
    expert="fabrivla_rl.envs.suites.mt50.expert:ScriptedExpert",
    group_average="mean of the four tier scores, the paper's MT50 average",
    reference_results=PAPER_TABLE1,
    task_sets={"mt10": MT10},
)

__all__ = ["INSTRUCTIONS", "SUITE", "TASKS", "TIERS"]
