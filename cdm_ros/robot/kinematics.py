"""Kinematics of the seven links over Pinocchio: link poses and point Jacobians.

Frames: everything is returned in the base frame (`base_link`, which is Pinocchio's
world: the arm is fixed-base). Link ids 0..6 follow `loaders.LINK_NAMES`.

One `pin.computeJointJacobians` per configuration gives every link's spatial Jacobian
in the base frame, J_l = [J_v0; J_w] (columns of joints that do not move link l are
zero): J_v0 is the velocity of the link's body point at the base origin. A point r fixed
on link l then has the positional Jacobian J(r) = J_v0 + J_w x r (column-wise).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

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
        # moves[l, k] = 1 where joint velocity k moves link l (the joints supporting it)
        moves = np.zeros((len(LINK_NAMES), self.model.nv))
        for link, fid in enumerate(self.frame_ids):
            for joint in self.model.supports[self.model.frames[int(fid)].parentJoint]:
                if joint > 0:  # 0 is the universe
                    idx = self.model.joints[joint].idx_v
                    moves[link, idx: idx + self.model.joints[joint].nv] = 1.0
        self._moves = moves[:, None, :]
        self._jac = np.zeros((len(LINK_NAMES), 6, self.model.nv))
        self._pos = np.zeros((len(LINK_NAMES), 3))
        self._rot = np.zeros((len(LINK_NAMES), 3, 3))
        self._poses_stale = True

    def update(self, q: np.ndarray) -> None:
        """Compute link placements and link Jacobians for joint angles q (7,) rad."""
        q = np.asarray(q, dtype=float)
        if np.array_equal(q, self.q):
            return
        self.q = q.copy()
        pin.computeJointJacobians(self.model, self.data, self.q)  # also forward kinematics
        self._jac = self._moves * self.data.J[None]  # (7, 6, 7): [J_v0; J_w] per link
        self._poses_stale = True  # link poses are read only when asked for (QP hot path)

    @contextmanager
    def at(self, q: np.ndarray) -> Iterator[Kinematics]:
        """The kinematics at joint angles q (7,) rad inside the `with` block, back at the
        configuration it had on entry afterwards (an exception too); for a second
        configuration's quantities (a window's oldest sample) amid work at the first."""
        back = self.q.copy()
        self.update(q)
        try:
            yield self
        finally:
            if not np.isnan(back).any():  # never updated before: nothing to go back to
                self.update(back)

    def link_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions (7, 3) m and rotations (7, 3, 3) of the link frames in base_link."""
        if self._poses_stale:
            pin.updateFramePlacements(self.model, self.data)
            for i, fid in enumerate(self.frame_ids):
                placement = self.data.oMf[int(fid)]
                self._pos[i], self._rot[i] = placement.translation, placement.rotation
            self._poses_stale = False
        return self._pos.copy(), self._rot.copy()

    def angular_jacobians(self) -> np.ndarray:
        """(7, 3, 7) angular velocity Jacobians of the links, base_link axes."""
        return self._jac[:, 3:, :].copy()

    def point_jacobians(self, link_ids: np.ndarray, points_base: np.ndarray) -> np.ndarray:
        """Positional Jacobians (N, 3, 7) of points (N, 3) fixed on links `link_ids` (N,)."""
        jac = self._jac[np.asarray(link_ids, dtype=int)]  # (N, 6, 7)
        omega = np.transpose(jac[:, 3:, :], (0, 2, 1))  # (N, 7, 3)
        r = np.asarray(points_base, dtype=float)[:, None, :]
        return jac[:, :3, :] + np.transpose(cross(omega, r), (0, 2, 1))
