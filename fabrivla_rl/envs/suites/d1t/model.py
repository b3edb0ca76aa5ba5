"""The authored D1-T-like arm: its MJCF scene, joint table and the numbers behind them.

No MJCF or URDF of the Unitree D1 / D1-T is reachable offline, so the model in
``d1t_scene.xml`` is authored. **Every number is an approximation** for a desktop arm of the
D1's class (six revolute joints, a parallel gripper, about half a metre of reach and two
kilograms); none comes from a Unitree drawing:

=====================  =============================  =====================================
quantity               value                          why
=====================  =============================  =====================================
link lengths           shoulder 0.115 m above the     reach ≈ 0.5 m from the shoulder, so
                       table; upper arm 0.21 m;       the whole 0.12–0.42 m workspace in
                       forearm 0.19 m (J3→J5); wrist  front of the base is reachable with
                       0.035 m; grip point 0.075 m    the gripper pointing down
                       beyond J6
joint limits           J1 ±2.35, J2 ±1.57, J3 ±2.4,   ±135° / ±90° class servo ranges;
                       J4 ±2.6, J5 ±1.9, J6 ±2.6 rad  wide enough for top-down grasps
gripper                two fingers, 0–30 mm each      a 36 mm cube fits with margin
                       (coupled by an equality)
masses                 2.08 kg in all (links 0.06–    a ~2 kg desktop arm; the cube 30 g
                       0.45 kg)
actuators              position servos, kp 60/80/60   joint targets tracked to < 0.01 rad
                       (J1–J3), 25/25/15 (J4–J6)      within 1 s (tested); force limits
                       N·m/rad, force limits 10/12/   3–12 N·m, 6 N per finger
                       10/4/4/3 N·m; gripper 300 N/m
gravity                compensated on the links       as the servo firmware's integral
                       (``gravcomp``)                 term would
control                10 Hz: 50 steps of 2 ms per    the paper: a 10-step prefix is one
                       control step                   second of motion
=====================  =============================  =====================================
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources

import mujoco
import numpy as np

SCENE_FILE = "d1t_scene.xml"
ARM_JOINTS = ("j1_waist", "j2_shoulder", "j3_elbow", "j4_forearm_roll", "j5_wrist_pitch", "j6_wrist_roll")
FINGER_JOINT = "finger_left"  # the other finger follows it (equality constraint)
SUBSTEPS = 50  # physics steps of 2 ms per control step (10 Hz)
#: The arm's start configuration: bent over the table, gripper down, fingers open.
HOME_QPOS = np.array([0.0, 0.25, 1.35, 0.0, 1.54, 0.0])


@lru_cache(maxsize=1)
def _scene_xml() -> str:
    return resources.files("fabrivla_rl.envs.suites.d1t").joinpath(SCENE_FILE).read_text()


def load_model() -> mujoco.MjModel:
    """A fresh model of the scene (each env edits its own lights and layout)."""
    return mujoco.MjModel.from_xml_string(_scene_xml())


def joint_limits(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` of the seven commanded joints: six arm joints, then one finger's opening."""
    ids = [model.joint(j).id for j in (*ARM_JOINTS, FINGER_JOINT)]
    return model.jnt_range[ids, 0].copy(), model.jnt_range[ids, 1].copy()
