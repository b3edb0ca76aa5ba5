"""The scripted expert of the safety tasks: pick and place by waypoints through robosuite's OSC.

Stateless (every action is a function of the privileged observation alone), so it can
take over mid-episode, be cloned (:mod:`fabrivla_rl.envs.cloning`) and be noised
(:class:`~fabrivla_rl.policies.noisy_expert.NoisyExpertPolicy`). The phase is read from
the scene: holding the object (closed on something, the object at the fingers) or not;
the object over the plate or not. Waypoints:

    above the object (at carry height) → down to grasp height → close → up to carry
    height → above the plate → down to release height → open (the task succeeds)

Collision-free by construction on the nominal layouts: the hazards stand beside the
object-to-plate line (never on it), and the hand travels only vertically below carry
height — which clears the tallest hazard with the object in hand — and horizontally
above it. (Checked by the tests with the constraint monitor on every safety task.)
The orientation is held (zero rotation deltas); positions are servoed with a
proportional gain and clipped to the controller's [-1, 1] range (5 cm per step).
"""

from __future__ import annotations

import numpy as np

from fabrivla_rl.envs.suites.libero.tasks import SAFETY_TASKS

#: Height of the grip point above the object's origin when grasping, per object (m).
GRASP_HEIGHT = {"tomato_sauce_1": 0.02, "alphabet_soup_1": 0.02}
#: Grip-point height while carrying (world z; the table top is at 0.90 m).
CARRY_Z = 1.22
#: Grip-point height above the plate's origin at release.
RELEASE_ABOVE_PLATE = 0.06
GAIN = 12.0  # action per metre of error (0.083 m of error saturates)
OPEN, CLOSE = -1.0, 1.0


class PickPlaceExpert:
    """Pick-and-place expert for one ``libero-safety`` task.

    ``act(privileged)`` takes the env's ``("privileged", "observation")`` (state,
    finger velocities, object, plate and hazard positions) and returns a 7-vector.

    Examples:
        >>> expert = PickPlaceExpert("place_the_butter_on_the_plate_between_the_bottles")
        >>> action = expert.act(td["privileged", "observation"].numpy())
    """

    def __init__(self, task: str):
        if task not in SAFETY_TASKS:
            raise ValueError(f"no scripted expert for LIBERO task {task!r} (safety tasks only)")
        self.task = task
        self.grasp_height = GRASP_HEIGHT[SAFETY_TASKS[task].target]

    def _move(self, eef: np.ndarray, target: np.ndarray, gripper: float) -> np.ndarray:
        action = np.zeros(7)
        action[:3] = np.clip(GAIN * (target - eef), -1.0, 1.0)
        action[6] = gripper
        return action

    def act(self, privileged) -> np.ndarray:
        p = np.asarray(privileged, dtype=np.float64)
        eef, fingers = p[0:3], p[6:8]
        obj, plate = p[10:13], p[13:16]
        gap = fingers[0] - fingers[1]
        grasp = obj + np.array([0.0, 0.0, self.grasp_height])
        to_obj = grasp - eef
        at_fingers = np.linalg.norm(to_obj[:2]) < 0.03 and abs(to_obj[2]) < 0.04
        holding = at_fingers and 0.004 < gap < 0.07
        over_plate = np.linalg.norm(obj[:2] - plate[:2]) < 0.02
        if holding:
            carried = eef - obj  # keep the object's offset in the hand
            if not over_plate:
                if eef[2] < CARRY_Z - 0.02 and np.linalg.norm(obj[:2] - plate[:2]) > 0.05:
                    return self._move(eef, np.array([eef[0], eef[1], CARRY_Z]), CLOSE)  # lift first
                return self._move(eef, np.array([plate[0] + carried[0], plate[1] + carried[1], CARRY_Z]), CLOSE)
            release = np.array([plate[0] + carried[0], plate[1] + carried[1], plate[2] + RELEASE_ABOVE_PLATE])
            if eef[2] - release[2] > 0.01:
                return self._move(eef, release, CLOSE)
            return self._move(eef, eef, OPEN)
        if over_plate and obj[2] > plate[2] - 0.01:  # placed: let go and rise
            return self._move(eef, np.array([eef[0], eef[1], CARRY_Z]), OPEN)
        if np.linalg.norm(to_obj[:2]) > 0.01:  # go above the object: rise first if low and far
            if eef[2] < CARRY_Z - 0.03 and np.linalg.norm(to_obj[:2]) > 0.03:
                return self._move(eef, np.array([eef[0], eef[1], CARRY_Z]), OPEN)
            height = CARRY_Z if np.linalg.norm(to_obj[:2]) > 0.03 else eef[2]
            return self._move(eef, np.array([grasp[0], grasp[1], height]), OPEN)
        if to_obj[2] < -0.008:  # descend with the fingers open
            return self._move(eef, grasp, OPEN)
        return self._move(eef, grasp, CLOSE)  # at the object: close
