"""The base F/T innovation: what the newest F/T reading holds that the DOB has not seen.

The observers (`cdm_ros.estimation.dob`) see a contact through the momentum it changes:
their estimate at sample k holds none of a force that began at k (`step_share(0)` = 0).
The F/T reading at k already does: the mount's reaction to the new force and to the
acceleration it causes is instantaneous (the rigid joint bearings transmit it at once).
With the DOB's estimate at k and the model, the reading is predicted,

    qdd = M(q)^-1 (tau_J + tau_ext_hat - C(q, qd) qd - g(q))     (Pinocchio's ABA)
    dh/dt = A_O(q) qdd + dA_O(q, qd) qd      (spatial momentum about the base origin)
    W_mount_pred = dh/dt - W_gravity(q) - F_ext_hat,

and the innovation nu = W_mount - W_mount_pred (6,) [N, N m] is sensor noise where the
estimate is current, and the new wrench seen through the mount, (A_O M^-1 J^T - G) f,
where a contact of force f began at this sample (or a force jumped). Constant sensor
offsets and the inertial model's errors enter the estimate and the prediction alike and
cancel to first order (validation: docs/eval/settings.md#newest-sample-onsets).

Its covariance follows from the sensor noise alone: the joint torque noise through
A_O M^-1, the F/T noise, and the estimate's own noise (a share K dt / (2 - K dt) of
the same, from earlier samples), so `OnsetStatistic` is a chi with 6 degrees of freedom
(median 2.4) where nothing changed. Frames: base_link; units N, N m.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from cdm_ros.constants import SIM_DT
from cdm_ros.estimation.dob import observer_gains
from cdm_ros.robot.contact_wrench import BASE_WRENCH_DIM
from cdm_ros.robot.loaders import load_pinocchio
from cdm_ros.robot.vec import skew


def momentum_matrix(model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray:
    """(6, 7) A_O M^-1 at q: how a joint torque (N m) moves the momentum rate about the
    base origin [N, N m]."""
    pin.ccrba(model, data, q, np.zeros(model.nv))
    ag = data.Ag  # (6, 7) about the CoM: [linear; angular]
    a_o = np.vstack([ag[:3], ag[3:] + skew(data.com[0]) @ ag[:3]])
    pin.computeMinverse(model, data, q)
    m_inv = np.triu(data.Minv) + np.triu(data.Minv, 1).T  # only the upper triangle is set
    return a_o @ m_inv


class OnsetStatistic:
    """The noise-weighted norm of an innovation (6,) at joint angles q (7,) rad.

    sigma_wrench: (13,) the sensors' noise in the W_ext layout (`SensorNoise.sigma_wrench`:
    7 joint torques N m, base force N, base torque N m); gains: the observers' (13,) 1/s.
    """

    def __init__(self, sigma_wrench: np.ndarray, gains: np.ndarray | None = None,
                 dt: float = SIM_DT) -> None:
        self.model, self.data = load_pinocchio()
        sigma = np.asarray(sigma_wrench, dtype=float)
        if sigma.shape != (13,) or not np.all(sigma > 0):
            raise ValueError(f"sigma_wrench must be 13 positive values, got {sigma}")
        k_dt = (observer_gains() if gains is None else np.asarray(gains, float)) * dt
        # The estimate's noise is a share k dt / (2 - k dt) of its sensors' (first order).
        share = 1.0 + k_dt / (2.0 - k_dt)
        self._var_joint = sigma[:7] ** 2 * share[:7]
        self._var_ft = sigma[7:] ** 2 * share[7:]

    def covariance(self, q: np.ndarray) -> np.ndarray:
        """(6, 6) the innovation's covariance at q [N, N m]^2."""
        b = momentum_matrix(self.model, self.data, np.asarray(q, dtype=float))
        return np.diag(self._var_ft) + (b * self._var_joint) @ b.T

    def __call__(self, q: np.ndarray, innovation: np.ndarray) -> float:
        nu = np.asarray(innovation, dtype=float)
        if nu.shape != (BASE_WRENCH_DIM,):
            raise ValueError(f"innovation: shape {nu.shape}, expected (6,)")
        chol = np.linalg.cholesky(self.covariance(q))
        return float(np.linalg.norm(np.linalg.solve(chol, nu)))

