"""Refinement's `newest_onset` (cdm_ros/inference/refinement.py): a contact that began at
the window's newest sample, which the DOB's estimate does not show yet, is counted from
the base F/T innovation; a first contact's onset is not a second contact."""

from __future__ import annotations

import numpy as np
import pytest
from test_innovation import _two_contact_rollout

from cdm_ros.constants import WINDOW_STEPS
from cdm_ros.estimation.dob import DisturbanceObserver
from cdm_ros.estimation.innovation import OnsetStatistic
from cdm_ros.inference.engine import ContactEstimate
from cdm_ros.inference.refinement import NEWEST_ONSET_MIN, Refinement
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.sensor_noise import DEFAULT_NOISE
from cdm_ros.sim.scenario import ScenarioSampler
from cdm_ros.sim.simulator import Simulator, contact_truth


@pytest.fixture(scope="module")
def refinement():
    return Refinement()


def _single_estimate(rec, end: int) -> ContactEstimate:
    """A single-contact estimate of the window ending at `end`: 40 samples around the
    first contact, 24 a few cm from it."""
    _, points, _, _ = contact_truth(rec, end, Kinematics())
    rng = np.random.default_rng(0)
    samples = np.concatenate([points[0] + rng.normal(0, 0.005, (40, 3)),
                              points[0] + rng.normal(0, 0.05, (24, 3))])
    return ContactEstimate(samples, 1, 0.1, points[:1].copy(), True, 0.0)


def _window(w: np.ndarray, end: int) -> np.ndarray:
    return w[end - WINDOW_STEPS + 1: end + 1]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_single_estimate_whose_newest_sample_begins_a_second_contact_is_dual(seed,
                                                                              refinement):
    sc, rec, w, nu = _two_contact_rollout(seed)
    s = sc.contacts[1].start_step
    est = _single_estimate(rec, s)
    args = (est, rec.q[s], w[s])
    assert refinement(*args, window=_window(w, s), innovation=nu[s]).n_contacts == 2
    # without the innovation, or with the lever off, one contact explains the window
    assert refinement(*args, window=_window(w, s)).n_contacts == 1
    assert Refinement(newest_onset=False)(*args, window=_window(w, s),
                                          innovation=nu[s]).n_contacts == 1
    # a sample before the onset the innovation is noise
    before = refinement(_single_estimate(rec, s - 1), rec.q[s - 1], w[s - 1],
                        window=_window(w, s - 1), innovation=nu[s - 1])
    assert before.n_contacts == 1


def test_the_first_contacts_onset_at_the_newest_sample_stays_one_contact(refinement):
    """A contact that begins at the window's newest sample, with none before it: the
    innovation stands out, but it is the only contact (the window's oldest sample holds
    none)."""
    sampler = ScenarioSampler(onset_fraction=1.0)
    rng = np.random.default_rng(3)
    sc = sampler.sample(rng)
    while not sc.contacts[0].start_step >= WINDOW_STEPS:
        sc = sampler.sample(rng)
    rec = Simulator().rollout(sc, np.random.default_rng(7))
    dob = DisturbanceObserver()
    w = dob.run(rec.q, rec.qd, rec.tau_joint, rec.wrench_mount)
    s = sc.contacts[0].start_step + 1  # the DOB holds a tenth of it
    nu = dob.innovation(rec.q[s], rec.qd[s], rec.tau_joint[s], rec.wrench_mount[s], w[s])
    assert OnsetStatistic(DEFAULT_NOISE.sigma_wrench())(rec.q[s], nu) >= NEWEST_ONSET_MIN
    out = refinement(_single_estimate(rec, s), rec.q[s], w[s], window=_window(w, s),
                     innovation=nu)
    assert out.n_contacts == 1
