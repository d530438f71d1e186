"""Eq. (1)'s A_i(q, r_i), evaluated fast for the QP: A_i = G_l [I_3; skew(r_i)].

`cdm_ros.robot.contact_wrench.wrench_matrices` is the definition; this is the same
matrix (a test holds the two equal to 1e-12) computed another way, because the QP
checker evaluates it on every call and `Kinematics.update` + `wrench_matrices` cost
~100 us per call on the development machine (Python overhead: seven frame-Jacobian
reads, link-pose reads, `np.cross`), while one `pin.computeJointJacobians` is < 1 us.

Why it holds: a point r fixed on link l has velocity v(r) = v_0 + w x r, where
(v_0, w) = J_l dq is the link's spatial velocity in the world (base_link) frame, v_0
the velocity of the body point at the base origin. So J(r) = J_v - skew(r) J_w, and
J(r)^T F = J_l^T [F; r x F]: a point force's joint torques are the transposed spatial
Jacobian applied to its wrench about the base origin, the same wrench the base
sensor sees. Hence

    A_i = G_l [I_3; skew(r_i)],   G_l = [J_l^T (7 x 6); I_6]   (13 x 6),

J_l: Pinocchio's world-frame joint Jacobian data.J (after computeJointJacobians,
columns [linear; angular]), with the columns of joints that do not move link l zeroed.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from cdm_ros.robot.contact_wrench import WRENCH_DIM
from cdm_ros.robot.kinematics import Kinematics

# Flat positions of skew(r)'s entries in a (13, 3) A_i (rows 10..12) and their sources.
_SKEW_AT = 30 + np.array([1, 2, 3, 5, 6, 7])
_SKEW_FROM = np.array([2, 1, 2, 0, 1, 0])
_SKEW_SIGN = np.array([-1.0, 1.0, 1.0, -1.0, -1.0, 1.0])
_EYE_AT = np.array([21, 25, 29])  # rows 7..9: I_3


class WrenchModel:
    """A_i (N, 13, 3) for points on links, at the configuration of the last `update`.

    Frames and units: points in base_link (m); A maps forces in base_link (N) to the
    13-vector [joint torques N m (7), base force N (3), base torque about the base
    origin N m (3)]. Uses the model of `kin` with its own pinocchio.Data, so it neither
    needs nor disturbs `kin.update`.
    """

    def __init__(self, kin: Kinematics | None = None) -> None:
        self.kin = kin if kin is not None else Kinematics()
        self.model = self.kin.model
        self.data = self.model.createData()
        n_links = len(self.kin.frame_ids)
        # moves[l, k]: joint velocity k moves link l (the joints supporting its frame).
        moves = np.zeros((n_links, self.model.nv))
        for link, fid in enumerate(self.kin.frame_ids):
            for joint in self.model.supports[self.model.frames[int(fid)].parentJoint]:
                if joint > 0:  # 0 is the universe
                    start = self.model.joints[joint].idx_v
                    moves[link, start:start + self.model.joints[joint].nv] = 1.0
        self._moves = moves[:, :, None]
        self._jt = np.full((n_links, self.model.nv, 6), np.nan)  # J_l^T, until update

    def update(self, q: np.ndarray) -> None:
        """Set the configuration q (7,) rad."""
        pin.computeJointJacobians(self.model, self.data, np.asarray(q, dtype=float))
        self._jt = self._moves * self.data.J.T  # (7 links, 7 joints, 6)

    def matrices(self, link_ids: np.ndarray, points_base: np.ndarray) -> np.ndarray:
        """A_i (N, 13, 3) for points (N, 3) m on links (N,), base_link."""
        p = np.asarray(points_base, dtype=float).reshape(-1, 3)
        n = len(p)
        a = np.zeros((n, WRENCH_DIM, 3))
        flat = a.reshape(n, 3 * WRENCH_DIM)  # a view: a is contiguous
        flat[:, _SKEW_AT] = p[:, _SKEW_FROM] * _SKEW_SIGN
        flat[:, _EYE_AT] = 1.0
        jt = self._jt[np.asarray(link_ids, dtype=int).reshape(-1)]  # (N, 7, 6)
        a[:, :7] = jt[:, :, :3] + jt[:, :, 3:] @ a[:, 10:]
        return a
