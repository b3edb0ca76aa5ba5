"""A MuJoCo scene of a Unitree D1-T-like arm placing a cube on a tray (§5.5 of the paper).

Everything that names the D1-T lives in this folder: the authored model (``d1t_scene.xml``,
its numbers in :mod:`.model`), the task table and layout ranges (:mod:`.tasks`), the env
(:mod:`.env`), inverse kinematics (:mod:`.kinematics`) and the scripted expert
(:mod:`.expert`). Only ``mujoco`` is needed. Layouts are sampled from ``(seed, variant)``
with the standard seed split table; the obstacle layout and the night lighting are scene
settings (run conditions ``layout@obstacle`` and ``lighting@night``).
"""

from fabrivla_rl.envs.seeds import SPLITS
from fabrivla_rl.envs.suite import Embodiment, Layouts, Suite
from fabrivla_rl.envs.suites.d1t.tasks import DEFAULT_HORIZON, INSTRUCTIONS, LAYOUTS, LIGHTING, TASK

#: Six joint angles and the gripper as normalised joint-position targets; the paper's H_e = 10
#: at 10 Hz; head embodiment 1 (0: Meta-World's Sawyer, 2: the Franka of LIBERO).
D1T_ARM = Embodiment("unitree-d1t", action_dim=7, state_dim=7, n_exec=10, horizon=DEFAULT_HORIZON, control_hz=10)

SUITE = Suite(
    name="d1t",
    description="D1-T cube-to-tray",
    tasks=(TASK,),
    groups={"d1t": (TASK,)},
    instructions=INSTRUCTIONS,
    embodiment=D1T_ARM,
    layouts=Layouts("sampled", SPLITS),
    cameras=("third_person", "wrist"),
    env="fabrivla_rl.envs.suites.d1t.env:D1TEnv",
    expert="fabrivla_rl.envs.suites.d1t.expert:CubeToTrayExpert",
    group_average="success rate",
    scene_settings={"lighting": tuple(LIGHTING), "layout": LAYOUTS},
)

__all__ = ["SUITE"]
