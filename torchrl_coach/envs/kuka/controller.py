"""Cartesian control of the iiwa's pusher tip: damped-least-squares differential IK.

Each control step the environment asks for a pusher-tip position (current
position plus the policy's delta, at a fixed height) while the flange keeps a
fixed orientation (pointing down). :class:`DifferentialIKController` turns
that 6-D task into joint position targets for the arm's joint servos:

* a few damped-least-squares steps ``dq = J^T (J J^T + lambda^2 I)^-1 e`` on a
  scratch copy of the kinematics, starting from the previous joint target (so
  the redundant elbow motion stays continuous);
* the arm's seventh degree of freedom is used, in the task's null space, to
  stay near the home posture and away from the joint limits;
* every target is clipped inside the joint limits with a margin, and the
  servos' control range is the joint range, so the arm never leaves its limits.
"""

from __future__ import annotations

import mujoco
import numpy as np

from torchrl_coach.envs.kuka.model import JOINT_LIMITS, JOINT_NAMES


def rotation_error(current: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """Rotation vector-like error (3,) that turns ``current`` towards ``desired`` (3x3 each).

    The axial part of ``desired @ current.T``: exact axis, magnitude ``sin(angle)``,
    which is all a small-step IK needs (and far cheaper than three cross products).
    """
    m = desired @ current.T
    return 0.5 * np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])


class DifferentialIKController:
    """Joint targets that put a site at a commanded position with a fixed orientation.

    Args:
        model: the MuJoCo model holding the arm (joints ``a1`` .. ``a7``).
        site: the controlled site (the pusher tip).
        q_home: home joint configuration (7,), the null-space attractor.
        damping: the ``lambda`` of the damped least squares [m] (bounds the joint step
            near singularities).
        iterations: IK steps per command (a command moves at most a centimetre from the
            previous one, where one step already leaves an error far under a millimetre).
        null_gain: fraction of the way back to the home posture per step, in the null space.
        limit_gain: strength of the null-space push away from nearby joint limits [rad].
        limit_margin: targets stay this far inside each joint limit [rad].
        max_joint_step: largest change of a joint target per command [rad].
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        site: str,
        q_home: np.ndarray,
        *,
        damping: float = 0.03,
        iterations: int = 1,
        null_gain: float = 0.05,
        limit_gain: float = 0.05,
        limit_margin: float = np.deg2rad(3.0),
        max_joint_step: float = 0.15,
    ) -> None:
        self.model = model
        self._data = mujoco.MjData(model)  # scratch kinematics, never stepped
        self.site_id = model.site(site).id
        self.qpos_adr = np.array([model.jnt_qposadr[model.joint(j).id] for j in JOINT_NAMES])
        self.dof_adr = np.array([model.jnt_dofadr[model.joint(j).id] for j in JOINT_NAMES])
        self.lower = -JOINT_LIMITS + limit_margin
        self.upper = JOINT_LIMITS - limit_margin
        self.q_home = np.clip(np.asarray(q_home, dtype=float), self.lower, self.upper)
        self.damping2 = float(damping) ** 2
        self.iterations = int(iterations)
        self.null_gain = float(null_gain)
        self.limit_gain = float(limit_gain)
        self.max_joint_step = float(max_joint_step)
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self.q_target = self.q_home.copy()
        self.orientation = self.site_pose(self.q_home)[1]

    def site_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position (3,) and rotation matrix (3x3) of the site at joint configuration ``q``."""
        d = self._data
        d.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(self.model, d)
        return d.site_xpos[self.site_id].copy(), d.site_xmat[self.site_id].reshape(3, 3).copy()

    def reset(self, q: np.ndarray, orientation: np.ndarray | None = None) -> None:
        """Start from joint configuration ``q``; hold ``orientation`` (default: the one at ``q``)."""
        self.q_target = np.clip(np.asarray(q, dtype=float), self.lower, self.upper)
        self.orientation = (
            self.site_pose(self.q_target)[1] if orientation is None else np.array(orientation)
        )

    def solve(self, position: np.ndarray) -> np.ndarray:
        """Joint target (7,) that puts the site at ``position`` (3,) with the held orientation."""
        d, m = self._data, self.model
        q = self.q_target.copy()
        eye = np.eye(7)
        for _ in range(self.iterations):
            d.qpos[self.qpos_adr] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self.site_id)
            jac = np.vstack([self._jacp[:, self.dof_adr], self._jacr[:, self.dof_adr]])
            err = np.concatenate(
                [
                    position - d.site_xpos[self.site_id],
                    rotation_error(d.site_xmat[self.site_id].reshape(3, 3), self.orientation),
                ]
            )
            # J# = J^T (J J^T + l^2 I)^-1, and the null-space projector I - J# J.
            jj = jac @ jac.T
            jj[np.diag_indices(6)] += self.damping2
            j_pinv = np.linalg.solve(jj, jac).T
            dq = j_pinv @ err
            # Null space: back towards home, and pushed away from any limit it nears.
            span = self.upper - self.lower
            mid = 0.5 * (self.upper + self.lower)
            away = -(((q - mid) / (0.5 * span)) ** 3)  # only grows near the limits
            dq += (eye - j_pinv @ jac) @ (
                self.null_gain * (self.q_home - q) + self.limit_gain * away
            )
            step = np.max(np.abs(dq))
            if step > self.max_joint_step:
                dq *= self.max_joint_step / step
            q = np.clip(q + dq, self.lower, self.upper)
        self.q_target = q
        return q

    def tracking_error(self, position: np.ndarray) -> float:
        """Distance [m] between ``position`` and where the current joint target puts the site."""
        return float(np.linalg.norm(self.site_pose(self.q_target)[0] - position))


__all__ = ["DifferentialIKController", "rotation_error"]
