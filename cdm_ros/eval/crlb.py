"""Cramer-Rao bound on a single contact's location: what the sensors allow at best.

Model (eq. 1) over one observation window: T independent 1 kHz samples
    W_k = A(q, r) F + n_k,   n_k ~ N(0, Sigma),   Sigma = diag(sigma_wrench^2)
with the simulator's sensor noise (`SensorNoise.sigma_wrench`: joint torque, base force
and base torque channels) and a static contact. The contact point moves in the tangent
plane of the surface at the true point, r = r0 + u t1 + v t2; the force F (3) is a
nuisance parameter. With theta = (u, v, F) and G = dW/dtheta (13 x 5),
    I(theta) = T G^T Sigma^-1 G,
and the bound on the location error is sqrt(trace of the (u, v) block of I^-1): the
smallest RMS distance (m) any unbiased estimator of r can reach from that window.
"""

from __future__ import annotations

import numpy as np

from cdm_ros.constants import WINDOW_STEPS
from cdm_ros.robot.contact_wrench import wrench_matrices, wrench_point_derivative
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.vec import tangent_basis
from cdm_ros.sim.sensors import DEFAULT_NOISE, SensorNoise


def location_bound(kin: Kinematics, link: int, point_base: np.ndarray,
                   normal_base: np.ndarray, force_base: np.ndarray,
                   noise: SensorNoise = DEFAULT_NOISE, samples: int = WINDOW_STEPS
                   ) -> float:
    """CRLB (m, RMS in the tangent plane) on one contact's location; `kin` at q."""
    links = np.array([link])
    a = wrench_matrices(kin, links, point_base[None])[0]  # (13, 3) dW/dF
    d_point = wrench_point_derivative(kin, links, point_base[None], force_base[None])[0]
    g = np.concatenate([d_point @ tangent_basis(normal_base).T, a], axis=1)  # (13, 5)
    info = samples * g.T @ (g / noise.sigma_wrench()[:, None] ** 2)
    try:
        cov = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return float("inf")  # the location is not identifiable from this window
    return float(np.sqrt(max(cov[0, 0] + cov[1, 1], 0.0)))
