"""How much of a contact the DOB has seen at a window's end: a contact that began a
millisecond or two before it is, in the observation, not there yet.

The observers (`cdm_ros.estimation.dob`) are discrete first-order filters with gain K:
to a wrench that steps on at sample s, their output at sample s + k is at most the
share phi(k) = 1 - (1 - K dt)^k of it (phi(0) = 0: the momentum of sample s does not yet
hold the force applied during it; K dt = 0.1 at 1 kHz, so phi(1) = 0.10, phi(2) = 0.19,
phi(5) = 0.41; the arm's own response takes up to a quarter of that, test_eval_visibility).
A contact is visible when that share of its wrench A F stands out of the DOB's noise:
its noise-weighted norm is at least VISIBLE_SNR. Evaluation only (the truth is needed);
Table I's figures over the windows whose every contact is visible say what the
estimators do where the observation can tell.
"""

from __future__ import annotations

import numpy as np

from cdm_ros.estimation.dob import step_share
from cdm_ros.robot.contact_wrench import wrench_matrices
from cdm_ros.robot.kinematics import Kinematics

VISIBLE_SNR = 3.0
"""A contact is visible when the DOB's share of its wrench is at least this many noise
sigmas (noise-weighted norm): the rule `rival_contacts` uses for "explains as well"."""


def seen_share(age_steps: np.ndarray) -> np.ndarray:
    """(n, 13) phi(k) per channel of contacts that began age_steps (n,) samples ago."""
    return step_share(np.asarray(age_steps, dtype=float).reshape(-1))


def contact_snr(kin: Kinematics, links: np.ndarray, points_base: np.ndarray,
                forces_base: np.ndarray, age_steps: np.ndarray, sigma: np.ndarray
                ) -> np.ndarray:
    """(n,) the noise-weighted norm of the share of each contact's wrench the DOB has
    seen. kin at the window's q; links (n,), points (n, 3) m and forces (n, 3) N in
    base_link; age_steps (n,) samples since each began; sigma (13,) the DOB's noise."""
    if len(links) == 0:
        return np.zeros(0)
    a = wrench_matrices(kin, np.asarray(links, int), np.asarray(points_base, float))
    wrench = np.einsum("nij,nj->ni", a, np.asarray(forces_base, float).reshape(-1, 3))
    return np.linalg.norm(seen_share(age_steps) * wrench / sigma, axis=1)


def all_visible(snr: np.ndarray) -> bool:
    """Whether every contact of a window is visible (`contact_snr` >= VISIBLE_SNR)."""
    return bool(np.all(np.asarray(snr) >= VISIBLE_SNR))
