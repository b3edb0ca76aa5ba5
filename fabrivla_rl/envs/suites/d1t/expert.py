"""The scripted expert of the D1-T scene: waypoints through inverse kinematics on MuJoCo's Jacobians.

Stateless (every action is a function of the privileged observation alone), so it can take
over mid-episode, be cloned (:mod:`fabrivla_rl.envs.cloning`) and be noised
(:class:`~fabrivla_rl.policies.noisy_expert.NoisyExpertPolicy`). The phase is read from the
scene (holding the cube or not, the cube over the tray or not); the waypoints are

    above the cube → down to grasp → close → lift → above the tray → down → open → up

The grip point moves towards the current waypoint by at most :data:`MAX_STEP` per control
step, along straight lines (vertical below :data:`CARRY_Z`, horizontal at it), with the
gripper pointing down and its closing axis along the cube's faces; :class:`ArmIK` turns
that pose into the seven joint targets of the action.
"""

from __future__ import annotations

import numpy as np

from fabrivla_rl.envs.suites.d1t.kinematics import ArmIK, top_down_rotation
from fabrivla_rl.envs.suites.d1t.model import joint_limits
from fabrivla_rl.envs.suites.d1t.tasks import CUBE_HALF, TASK

CARRY_Z = 0.11  # grip-point height (m above the table) while travelling
MAX_STEP = 0.02  # m of grip-point motion per control step (0.2 m/s at 10 Hz)
RELEASE_Z = 0.008 + CUBE_HALF + 0.006  # grip point at release: the cube just above the tray floor
HOLD_OPENING = (0.008, 0.0145)  # finger opening (m) when closed on the cube (touching at ~0.014)
OPEN, CLOSE = -1.0, 1.0


def cube_yaw(quat: np.ndarray) -> float:
    """The cube's yaw (rad) from its orientation quaternion (w, x, y, z), folded into ±45°."""
    w, x, y, z = quat
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return float((yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)


class CubeToTrayExpert:
    """Pick-and-place expert for ``cube_to_tray``.

    ``act(privileged)`` takes the env's ``("privileged", "observation")`` (joint state, grip
    point, cube pose, tray and obstacle positions) and returns a normalised 7-vector.

    Examples:
        >>> expert = CubeToTrayExpert("cube_to_tray")
        >>> action = expert.act(td["privileged", "observation"].numpy())
        >>> action.shape
        (7,)
    """

    def __init__(self, task: str = TASK):
        if task != TASK:
            raise ValueError(f"no scripted expert for D1-T task {task!r}")
        self.task = task
        self.ik = ArmIK()
        self._low, self._high = joint_limits(self.ik.model)

    def _move(self, q: np.ndarray, grip: np.ndarray, waypoint: np.ndarray, yaw: float, gripper: float) -> np.ndarray:
        delta = waypoint - grip
        distance = np.linalg.norm(delta)
        target = waypoint if distance <= MAX_STEP else grip + delta * (MAX_STEP / distance)
        joints = self.ik.solve(q, target, top_down_rotation(yaw))
        arm = 2.0 * (joints - self._low[:6]) / (self._high[:6] - self._low[:6]) - 1.0
        return np.append(arm, gripper)

    def act(self, privileged) -> np.ndarray:
        p = np.asarray(privileged, dtype=np.float64)
        q, opening, grip = p[0:6], p[6], p[7:10]
        cube, quat, tray = p[10:13], p[13:17], p[17:20]
        yaw = cube_yaw(quat)
        to_cube = cube - grip
        flat = np.linalg.norm(to_cube[:2])
        at_fingers = flat < 0.015 and abs(to_cube[2]) < 0.015
        holding = at_fingers and HOLD_OPENING[0] < opening < HOLD_OPENING[1]
        over_tray = np.linalg.norm(cube[:2] - tray[:2]) < 0.01
        if holding:
            carried = grip[:2] - cube[:2]  # keep the cube where it sits between the fingers
            if over_tray:
                if grip[2] > RELEASE_Z + 0.004:
                    return self._move(q, grip, np.array([*(tray[:2] + carried), RELEASE_Z]), yaw, CLOSE)
                return self._move(q, grip, grip, yaw, OPEN)
            if grip[2] < CARRY_Z - 0.01 and np.linalg.norm(cube[:2] - tray[:2]) > 0.03:
                return self._move(q, grip, np.array([*grip[:2], CARRY_Z]), yaw, CLOSE)  # lift first
            return self._move(q, grip, np.array([*(tray[:2] + carried), CARRY_Z]), yaw, CLOSE)
        on_tray = np.linalg.norm(cube[:2] - tray[:2]) < 0.04 and cube[2] < CUBE_HALF + 0.02
        if on_tray:  # placed: let go and rise
            return self._move(q, grip, np.array([*grip[:2], CARRY_Z]), yaw, OPEN)
        if flat > 0.006:  # go above the cube: rise first when low and far from it
            if grip[2] < CARRY_Z - 0.02 and flat > 0.02:
                return self._move(q, grip, np.array([*grip[:2], CARRY_Z]), yaw, OPEN)
            height = CARRY_Z if flat > 0.02 else grip[2]
            return self._move(q, grip, np.array([*cube[:2], height]), yaw, OPEN)
        if to_cube[2] < -0.004:  # descend with the fingers open
            return self._move(q, grip, cube, yaw, OPEN)
        if opening < HOLD_OPENING[0]:  # closed on nothing: open again
            return self._move(q, grip, cube, yaw, OPEN)
        return self._move(q, grip, cube, yaw, CLOSE)  # at the cube: close
