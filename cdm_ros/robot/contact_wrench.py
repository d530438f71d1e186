"""Eq. (1) of the paper: what point contacts do to the proprioceptive sensors.

W_ext = sum_i A_i(q, r_i) F_i, with A_i = [J_i^T; I_3; skew(r_i)] (13 x 3):
the external joint torques (7, N m), then the base force (3, N) and the base torque
about the base origin (3, N m) of the contact forces. Points and forces in base_link.
This is the one definition used by the simulator's ground truth, the QP checker, the
refinement and the Cramer-Rao bound.
"""

from __future__ import annotations

import numpy as np

from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.vec import cross, skew

WRENCH_DIM = 13
JTS, BASE_F, BASE_T = slice(0, 7), slice(7, 10), slice(10, 13)
"""Index ranges of the joint torques, base force and base torque in a 13-vector."""
BASE_WRENCH_DIM = 6
"""A base wrench alone: [force x y z (N), torque x y z (N m)] at the base origin."""


def wrench_matrices(kin: Kinematics, link_ids: np.ndarray, points_base: np.ndarray
                    ) -> np.ndarray:
    """A_i for points (N, 3) on links (N,) at the configuration of `kin`: (N, 13, 3).

    Computed as A_i = [J_l^T; I_6] [I_3; skew(r_i)] with J_l the link's spatial Jacobian
    at the base origin: J(r)^T F = J_v0^T F + J_w^T (r x F).
    """
    points = np.asarray(points_base, dtype=float).reshape(-1, 3)
    n = len(points)
    a = np.zeros((n, WRENCH_DIM, 3))
    a[:, BASE_F] = np.eye(3)
    a[:, BASE_T] = skew(points)
    jac_t = np.transpose(kin._jac[np.asarray(link_ids, dtype=int).reshape(-1)], (0, 2, 1))
    a[:, JTS] = jac_t[:, :, :3] + jac_t[:, :, 3:] @ a[:, BASE_T]
    return a


def contact_wrench(kin: Kinematics, link_ids: np.ndarray, points_base: np.ndarray,
                   forces_base: np.ndarray) -> np.ndarray:
    """W_ext (13,) of point forces (N, 3) N at points (N, 3) on links (N,)."""
    a = wrench_matrices(kin, link_ids, points_base)
    return np.einsum("nij,nj->i", a, np.atleast_2d(forces_base))


def wrench_point_derivative(kin: Kinematics, link_ids: np.ndarray, points_base: np.ndarray,
                            forces_base: np.ndarray) -> np.ndarray:
    """d(A_i(r_i) F_i)/d r_i (N, 13, 3): how W_ext changes as each contact point moves on
    its link with its force held fixed (q fixed).

    Joint rows: column j of J is v_j + w_j x (r - p_link), so d(J^T F)_j / dr = F x w_j.
    Base force rows: 0. Base torque rows: d(r x F)/dr = -skew(F).
    """
    link_ids = np.asarray(link_ids, dtype=int)
    forces = np.atleast_2d(np.asarray(forces_base, dtype=float))
    omega = kin.angular_jacobians()[link_ids]  # (N, 3, 7)
    d_joint = cross(forces[:, None, :], np.transpose(omega, (0, 2, 1)))  # (N, 7, 3)
    d_base_f = np.zeros((len(forces), 3, 3))
    return np.concatenate([d_joint, d_base_f, -skew(forces)], axis=1)
