"""The base F/T innovation (cdm_ros/estimation/innovation.py, DisturbanceObserver's
innovation and update_with_innovation): noise where nothing changed, a contact at the
very sample it begins, before the DOB's estimate shows any of it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cdm_ros.estimation.dob import DisturbanceObserver
from cdm_ros.estimation.innovation import OnsetStatistic
from cdm_ros.sensor_noise import DEFAULT_NOISE, NOISE_FREE
from cdm_ros.sim.scenario import ScenarioSampler
from cdm_ros.sim.simulator import Simulator

SETTLED = 60
"""Samples after a contact's onset from which the DOB has closed all but 0.2 % of it."""


def _two_contact_rollout(seed: int, noise=DEFAULT_NOISE, second: bool = True):
    """A clean-world scenario whose second contact begins at sample 150, rolled out with
    the noise stream 7 (so that with and without the second contact the sensors draw
    the same noise); returns the scenario, recording, DOB estimates and innovations."""
    sc = ScenarioSampler().sample(np.random.default_rng(seed))
    assert len(sc.contacts) == 2 and sc.contacts[1].start_step == 150
    if not second:
        sc = replace(sc, contacts=sc.contacts[:1])
    rec = Simulator(noise=noise).rollout(sc, np.random.default_rng(7))
    dob = DisturbanceObserver()
    w = dob.run(rec.q, rec.qd, rec.tau_joint, rec.wrench_mount)
    nu = np.array([dob.innovation(rec.q[k], rec.qd[k], rec.tau_joint[k], rec.wrench_mount[k],
                                  w[k]) for k in range(len(w))])
    return sc, rec, w, nu


@pytest.fixture(scope="module")
def statistic():
    return OnsetStatistic(DEFAULT_NOISE.sigma_wrench())


def _settled(n: int, onsets: list[int]) -> np.ndarray:
    """The samples at which every contact that has begun began SETTLED or more ago."""
    k = np.arange(n)
    return np.all([(k < s) | (k >= s + SETTLED) for s in onsets], axis=0) & (k >= SETTLED)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_free_the_model_predicts_the_ft_reading_except_where_a_force_began(seed,
                                                                                statistic):
    sc, rec, w, nu = _two_contact_rollout(seed, NOISE_FREE)
    quiet = _settled(len(w), [c.start_step for c in sc.contacts])
    # MuJoCo's arm and Pinocchio's agree to these where the estimate is current
    assert np.abs(nu[quiet, :3]).max() < 0.1 and np.abs(nu[quiet, 3:]).max() < 0.05
    s = sc.contacts[1].start_step
    assert statistic(rec.q[s], nu[s]) > 10.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_innovation_is_chi_6_noise_where_nothing_changed(seed, statistic):
    sc, rec, w, nu = _two_contact_rollout(seed)
    quiet = np.flatnonzero(_settled(len(w), [c.start_step for c in sc.contacts]))
    z = np.array([statistic(rec.q[k], nu[k]) for k in quiet])
    # a chi with 6 degrees of freedom: median 2.37, 99.9 % below 4.8
    assert 2.0 < np.median(z) < 2.8 and z.max() < 6.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_new_contact_stands_out_of_the_innovation_at_its_first_sample_unseen_by_the_dob(
        seed, statistic):
    sc, rec, w, nu = _two_contact_rollout(seed)
    _, _, w_one, nu_one = _two_contact_rollout(seed, second=False)
    s = sc.contacts[1].start_step
    # the DOB's estimate at the onset is the one without the second contact, to the bit
    np.testing.assert_array_equal(w[s], w_one[s])
    assert statistic(rec.q[s], nu[s]) >= 8.0 > 2 * statistic(rec.q[s], nu_one[s])
    assert statistic(rec.q[s - 1], nu[s - 1]) < 4.0


def test_update_with_innovation_gives_update_and_the_innovation_of_its_estimate():
    _, rec, w, nu = _two_contact_rollout(0)
    dob = DisturbanceObserver()
    for k in range(200):
        r, innovation = dob.update_with_innovation(rec.q[k], rec.qd[k], rec.tau_joint[k],
                                                   rec.wrench_mount[k])
        np.testing.assert_allclose(r, w[k], rtol=0, atol=1e-6)
        np.testing.assert_allclose(innovation, nu[k], rtol=0, atol=1e-6)


def test_the_onset_statistic_refuses_a_wrong_shape_and_bad_noise(statistic):
    with pytest.raises(ValueError, match=r"innovation: shape \(13,\)"):
        statistic(np.zeros(7), np.zeros(13))
    with pytest.raises(ValueError, match="13 positive"):
        OnsetStatistic(np.zeros(13))
    cov = statistic.covariance(np.full(7, 0.3))
    np.testing.assert_allclose(cov, cov.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
