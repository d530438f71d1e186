"""The sensor-noise model the estimators assume (and the simulator draws from).

White Gaussian noise, independent per channel and per 1 kHz sample, given as standard
deviations. The defaults are the simulated Gen3's sensors (`cdm_ros.sim.sensors` uses
this very definition, so the simulator and the estimators agree by construction):
- joint torque sensors: sigma = 0.1 N m on every joint, a conservative figure for the
  strain-gauge torque sensors in actuators of this size (the same value the planning
  prototype used, see shared/design/MEASUREMENTS.md);
- base F/T sensor (ATI Mini85, SI-1900-80 calibration): sigma = 0.25 N per force axis and
  0.0125 N m per torque axis, the sensor's published resolution (1/4 N, 1/80 N m).
Encoders (q) and joint velocities are taken as exact: their noise is far below these.

On a real robot these are parameters of cdm_node (`joint_torque_noise_nm`, or per joint
`joint_torque_noise_per_joint_nm`, `base_force_noise_n`, `base_torque_noise_nm`; `cdm
calibrate BAG` estimates them from a recording): the refinement's residual weights, the
QP weights of the refined estimate and the contact detector's default thresholds all
follow them. This module is deliberately free of the simulator (and of ROS), so that
the estimators never import `cdm_ros.sim`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdm_ros.constants import N_JOINTS


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the measurement noise (per channel, per sample)."""

    joint_torque_nm: float | tuple[float, ...] = 0.1
    """Each joint torque sensor (N m): one value for every joint, or 7 (joint_1..7)."""
    base_force_n: float = 0.25
    """Each force axis of the base F/T sensor (N)."""
    base_torque_nm: float = 0.0125
    """Each torque axis of the base F/T sensor (N m)."""

    @property
    def joint_sigmas(self) -> np.ndarray:
        """(7,) sigma of each joint torque sensor (N m)."""
        sigmas = np.broadcast_to(np.asarray(self.joint_torque_nm, dtype=float), (N_JOINTS,))
        return sigmas.copy()

    def sigma_wrench(self) -> np.ndarray:
        """(13,) sigma per channel in the W_ext layout: 7 joint torques, base F, base T."""
        return np.concatenate([self.joint_sigmas, np.full(3, self.base_force_n),
                               np.full(3, self.base_torque_nm)])

    def corrupt(self, tau_joint: np.ndarray, ft_base: np.ndarray, rng: np.random.Generator
                ) -> tuple[np.ndarray, np.ndarray]:
        """Add noise to true readings: tau_joint (..., 7) N m and ft_base (..., 6) [N, N m]."""
        if np.ndim(self.joint_torque_nm) == 0:  # the stream the simulator always drew
            tau = tau_joint + rng.normal(0.0, self.joint_torque_nm, np.shape(tau_joint))
        else:
            tau = tau_joint + rng.normal(size=np.shape(tau_joint)) * self.joint_sigmas
        sig_ft = np.array([self.base_force_n] * 3 + [self.base_torque_nm] * 3)
        ft = ft_base + rng.normal(size=np.shape(ft_base)) * sig_ft
        return tau, ft


NOISE_FREE = SensorNoise(0.0, 0.0, 0.0)
DEFAULT_NOISE = SensorNoise()
"""The simulated Gen3's sensors (Gen3 joint torque sensors, ATI Mini85)."""
