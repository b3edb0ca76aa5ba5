"""Inverse kinematics of the D1-T-like arm with MuJoCo's Jacobians (no simulator state touched).

Damped least squares on the grip site's pose: position, and an orientation with the
gripper pointing down and its closing axis along a requested horizontal direction. The
solver works on its own :class:`mujoco.MjData`, so the expert can plan from an observation
without reading or writing the env's simulator.
"""

from __future__ import annotations

import mujoco
import numpy as np

from fabrivla_rl.envs.suites.d1t.model import ARM_JOINTS, load_model

DAMPING = 1e-3  # λ² of the damped least squares (m², rad²)
ORIENTATION_WEIGHT = 0.3  # metres per radian: trades orientation error against position error


def top_down_rotation(closing_yaw: float) -> np.ndarray:
    """World rotation of the grip frame: z down, closing axis (y) at ``closing_yaw`` in the table plane."""
    y = np.array([np.cos(closing_yaw), np.sin(closing_yaw), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.stack([np.cross(y, z), y, z], axis=1)


class ArmIK:
    """Joint angles that put the grip site at a pose, from a starting configuration.

    Examples:
        >>> ik = ArmIK()
        >>> q = ik.solve(HOME_QPOS, np.array([0.27, -0.1, 0.05]), top_down_rotation(0.0))
        >>> np.linalg.norm(ik.site_pose(q)[0] - [0.27, -0.1, 0.05]) < 1e-3
        True
    """

    def __init__(self):
        self.model = load_model()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in ARM_JOINTS])
        self._dadr = np.array([m.jnt_dofadr[m.joint(j).id] for j in ARM_JOINTS])
        self._low, self._high = m.jnt_range[[m.joint(j).id for j in ARM_JOINTS]].T
        self._site = m.site("grip").id
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))

    def _forward(self, q: np.ndarray) -> None:
        self.data.qpos[self._qadr] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def site_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(position, rotation matrix)`` of the grip site at arm configuration ``q``."""
        self._forward(np.asarray(q, dtype=np.float64))
        return self.data.site_xpos[self._site].copy(), self.data.site_xmat[self._site].reshape(3, 3).copy()

    def solve(
        self,
        q0: np.ndarray,
        position: np.ndarray,
        rotation: np.ndarray,
        *,
        iterations: int = 60,
        tolerance: float = 1e-4,
    ) -> np.ndarray:
        """Arm joint angles (within their limits) for the pose, starting from ``q0``."""
        q = np.clip(np.asarray(q0, dtype=np.float64).copy(), self._low, self._high)
        for _ in range(iterations):
            self._forward(q)
            x = self.data.site_xpos[self._site]
            r = self.data.site_xmat[self._site].reshape(3, 3)
            e_pos = position - x
            e_rot = 0.5 * sum(np.cross(r[:, i], rotation[:, i]) for i in range(3))
            error = np.concatenate([e_pos, ORIENTATION_WEIGHT * e_rot])
            if np.linalg.norm(error) < tolerance:
                break
            mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self._site)
            jac = np.vstack([self._jacp[:, self._dadr], ORIENTATION_WEIGHT * self._jacr[:, self._dadr]])
            step = jac.T @ np.linalg.solve(jac @ jac.T + DAMPING * np.eye(6), error)
            q = np.clip(q + step, self._low, self._high)
        return q
