"""Is the robot in contact? The rule cdm_node applies to the DOB estimate of each window.

Rule: a window is "in contact" when, at its last sample t,
    ||F_ext(t)|| >= force_threshold_n   or   max_j |tau_ext_j(t)| >= torque_threshold_nm.
Otherwise cdm_node publishes /contact_state 0, a DELETEALL marker and no samples, and
resets the history of Algorithm 2 (the contact ended, or has not begun).

Defaults are multiples of the observer's own noise. A first-order observer of gain K
(1/s), sampled every dt, passes white sensor noise of std sigma as std
sigma * sqrt(K dt / (2 - K dt)) ~ sigma * sqrt(K dt / 2) (0.22 sigma for K = 100 1/s at
1 kHz; measured 0.22 in simulation). With the simulated sensor noise (0.25 N per force
axis, 0.1 N m per joint) and k = 10:
- force: 10 * sqrt(3) * 0.056 N ~ 0.97 N (the norm of three noisy axes is ~sqrt(3)
  sigma), ten times below the smallest contact force of the dataset (10 N);
- torque: 10 * 0.022 N m ~ 0.22 N m on any joint.
False alarms from noise alone are then far below one per hour. cdm_node derives its
default thresholds this way from its noise parameters (`joint_torque_noise_nm`,
`base_force_noise_n`; `cdm_ros.sensor_noise`). On a real robot the residual of the
observer at rest (model and calibration errors) is usually larger than its noise:
measure it at rest and set the thresholds above it (msg_conventions.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cdm_ros.estimation.dob import DEFAULT_GAIN_BASE, DEFAULT_GAIN_JOINT
from cdm_ros.robot.contact_wrench import BASE_F, JTS
from cdm_ros.sensor_noise import DEFAULT_NOISE, SensorNoise

DEFAULT_K_SIGMA = 10.0


def observer_noise_gain(gain: float, dt: float) -> float:
    """Std of the observer output per unit std of white input noise (first order)."""
    a = gain * dt
    return math.sqrt(a / (2.0 - a))


@dataclass(frozen=True)
class ContactDetector:
    """The contact rule of the module docstring (thresholds in N and N m)."""

    force_threshold_n: float
    torque_threshold_nm: float

    @classmethod
    def from_noise(cls, noise: SensorNoise = DEFAULT_NOISE,
                   gain_joint: float = DEFAULT_GAIN_JOINT,
                   gain_base: float = DEFAULT_GAIN_BASE, dt: float = 1e-3,
                   k_sigma: float = DEFAULT_K_SIGMA) -> ContactDetector:
        """Thresholds at k_sigma times the observer's output noise (module docstring)."""
        sigma_f = noise.base_force_n * observer_noise_gain(gain_base, dt)
        # One threshold for every joint: the noisiest joint's (no false contact there).
        sigma_tau = float(noise.joint_sigmas.max()) * observer_noise_gain(gain_joint, dt)
        return cls(k_sigma * math.sqrt(3.0) * sigma_f, k_sigma * sigma_tau)

    def in_contact(self, wrench: np.ndarray) -> bool:
        """wrench: (13,) W_ext_hat at one sample, or (T, 13) a window (its last row)."""
        w = np.asarray(wrench, dtype=float)
        if w.ndim == 2:
            w = w[-1]
        force = float(np.linalg.norm(w[BASE_F]))
        torque = float(np.max(np.abs(w[JTS])))
        return force >= self.force_threshold_n or torque >= self.torque_threshold_nm


DEFAULT_DETECTOR = ContactDetector.from_noise()
"""Thresholds for the simulated Gen3 (about 0.97 N and 0.22 N m)."""
