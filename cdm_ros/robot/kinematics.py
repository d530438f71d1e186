"""Kinematics of the seven links over Pinocchio: link poses and point Jacobians.

Frames: everything is returned in the base frame (`base_link`, which is Pinocchio's
world: the arm is fixed-base). Link ids 0..6 follow `loaders.LINK_NAMES`.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from cdm_ros.robot.loaders import LINK_NAMES, load_pinocchio
from cdm_ros.robot.vec import cross


class Kinematics:
    """Forward kinematics and positional Jacobians at points on the links.

    Call `update(q)` once per configuration, then query any number of points. Not
    thread-safe (holds one pinocchio.Data).
    """

    def __init__(self) -> None:
        self.model, self.data = load_pinocchio()
        self.frame_ids = np.array([self.model.getFrameId(n) for n in LINK_NAMES])
        self.q = np.full(self.model.nq, np.nan)
        self._jac_lwa = np.zeros((len(LINK_NAMES), 6, self.model.nv))

    def update(self, q: np.ndarray) -> None:
        """Compute link placements and link Jacobians for joint angles q (7,) rad."""
        q = np.asarray(q, dtype=float)
        if np.array_equal(q, self.q):
            return
        self.q = q.copy()
        pin.computeJointJacobians(self.model, self.data, self.q)
        pin.updateFramePlacements(self.model, self.data)
        for i, fid in enumerate(self.frame_ids):
            self._jac_lwa[i] = pin.getFrameJacobian(
                self.model, self.data, int(fid), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)

    def link_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions (7, 3) m and rotations (7, 3, 3) of the link frames in base_link."""
        pos = np.array([self.data.oMf[int(f)].translation for f in self.frame_ids])
        rot = np.array([self.data.oMf[int(f)].rotation for f in self.frame_ids])
        return pos, rot

    def angular_jacobians(self) -> np.ndarray:
        """(7, 3, 7) angular velocity Jacobians of the links, base_link axes."""
        return self._jac_lwa[:, 3:, :].copy()

    def point_jacobians(self, link_ids: np.ndarray, points_base: np.ndarray) -> np.ndarray:
        """Positional Jacobians (N, 3, 7) of points (N, 3) fixed on links `link_ids` (N,).

        J = Jv - skew(r - p_link) Jw, i.e. column j is v_j + w_j x (r - p_link).
        """
        link_ids = np.asarray(link_ids, dtype=int)
        pos, _ = self.link_poses()
        jac = self._jac_lwa[link_ids]  # (N, 6, 7)
        lever = np.asarray(points_base, dtype=float) - pos[link_ids]  # (N, 3)
        omega = np.transpose(jac[:, 3:, :], (0, 2, 1))  # (N, 7, 3)
        return jac[:, :3, :] + np.transpose(cross(omega, lever[:, None, :]), (0, 2, 1))
