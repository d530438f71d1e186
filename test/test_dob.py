"""The disturbance observers recover eq. (1) from simulated proprioception."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cdm_ros.constants import SECOND_CONTACT_STEP
from cdm_ros.dataset.validate import observer_noise_sigma
from cdm_ros.estimation.dob import DisturbanceObserver
from cdm_ros.robot.contact_wrench import contact_wrench
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.sim.scenario import Scenario, ScenarioSampler
from cdm_ros.sim.sensors import DEFAULT_NOISE, NOISE_FREE
from cdm_ros.sim.simulator import Simulator, contact_truth

SETTLED = (SECOND_CONTACT_STEP - 10, 299)
"""Sample indices at which the observer has settled after the last onset."""


@pytest.fixture(scope="module")
def scenarios():
    sampler = ScenarioSampler()
    rng = np.random.default_rng(21)
    return [sampler.sample(rng) for _ in range(12)]


def _truth(rec, step, kin):
    links, points, _, forces = contact_truth(rec, step, kin)
    return contact_wrench(kin, links, points, forces)


def test_noise_free_estimate_matches_eq1_within_2_percent(scenarios):
    sim, dob, kin = Simulator(noise=NOISE_FREE), DisturbanceObserver(), Kinematics()
    for sc in scenarios:
        rec = sim.rollout(sc, np.random.default_rng(0))
        w_hat = dob.run(rec.q, rec.qd, rec.tau_joint, rec.wrench_mount)
        for step in SETTLED:
            w_true = _truth(rec, step, kin)
            assert np.linalg.norm(w_hat[step] - w_true) < 0.02 * np.linalg.norm(w_true)


def test_without_contact_the_estimate_stays_zero(scenarios):
    sc = scenarios[0]
    never = Scenario(sc.q0, tuple(replace(c, start_step=10**6) for c in sc.contacts))
    rec = Simulator(noise=NOISE_FREE).rollout(never, np.random.default_rng(0))
    w_hat = DisturbanceObserver().run(rec.q, rec.qd, rec.tau_joint, rec.wrench_mount)
    assert np.abs(w_hat).max() < 1e-6


def test_online_update_equals_offline_run(scenarios):
    sim = Simulator(noise=DEFAULT_NOISE)
    rec = sim.rollout(scenarios[1], np.random.default_rng(1))
    offline = DisturbanceObserver().run(rec.q, rec.qd, rec.tau_joint, rec.wrench_mount)
    dob = DisturbanceObserver()
    online = np.array([dob.update(*row) for row in zip(rec.q, rec.qd, rec.tau_joint,
                                                       rec.wrench_mount)])
    assert np.abs(offline - online).max() < 1e-9
    dob.reset()
    assert np.abs(dob.update(rec.q[5], rec.qd[5], rec.tau_joint[5], rec.wrench_mount[5])).max() == 0


def test_noisy_residual_is_at_the_filtered_noise_level(scenarios):
    sim = Simulator(noise=DEFAULT_NOISE)
    quiet = Simulator(noise=NOISE_FREE)
    errors = []
    for i, sc in enumerate(scenarios):
        rng = np.random.default_rng(i)
        noisy_hat = DisturbanceObserver().run(*_signals(sim.rollout(sc, rng)))
        clean_hat = DisturbanceObserver().run(*_signals(quiet.rollout(sc, rng)))
        errors.append(noisy_hat[100:] - clean_hat[100:])
    rms = np.sqrt((np.concatenate(errors) ** 2).mean(0))
    ratio = rms / observer_noise_sigma()
    assert np.all((ratio > 0.7) & (ratio < 1.3)), ratio


def _signals(rec):
    return rec.q, rec.qd, rec.tau_joint, rec.wrench_mount


def _per_sample_terms(dob, q, qd):
    """M qd, C^T qd - g, hg and the CoM of one sample, straight from Pinocchio."""
    import pinocchio as pin

    model, data = dob.model, dob.data
    pin.computeAllTerms(model, data, q, qd)
    upper = np.triu(np.ones((model.nv, model.nv), dtype=bool))
    p = np.where(upper, data.M, data.M.T) @ qd
    beta = pin.computeCoriolisMatrix(model, data, q, qd).T @ qd - data.g
    return p, beta, data.hg.vector.copy(), data.com[0].copy()


def test_batched_pinocchio_terms_equal_the_per_sample_calls_to_the_bit(scenarios):
    rec = Simulator(noise=DEFAULT_NOISE).rollout(scenarios[2], np.random.default_rng(2))
    dob = DisturbanceObserver()
    batch = dob._raw_terms(rec.q, rec.qd)
    reference = [np.array(a) for a in
                 zip(*(_per_sample_terms(DisturbanceObserver(), q, v)
                       for q, v in zip(rec.q[::10], rec.qd[::10])))]
    for got, want in zip(batch, reference):
        assert np.array_equal(got[::10], want)


def test_whole_recording_signals_equal_one_sample_batches_to_the_bit(scenarios):
    """The batched signals of a whole recording (`run`, the dataset's path) do not depend
    on the batch: one-sample batches give the same momenta and rates to the bit."""
    rec = Simulator(noise=DEFAULT_NOISE).rollout(scenarios[3], np.random.default_rng(3))
    dob = DisturbanceObserver()
    x, u = dob._signals(rec.q, rec.qd, rec.tau_joint, rec.wrench_mount)
    for i in (0, 1, 150, 299):
        xi, ui = dob._signals(rec.q[i:i + 1], rec.qd[i:i + 1], rec.tau_joint[i:i + 1],
                              rec.wrench_mount[i:i + 1])
        assert np.array_equal(xi[0], x[i]) and np.array_equal(ui[0], u[i])


def test_onesample_signals_equal_the_whole_recording_signals_to_rounding(scenarios):
    """`update`'s one-sample path (dob_node's, at 1 kHz) computes the momenta and rates
    `run` computes for the whole recording (the dataset's), to rounding."""
    rec = Simulator(noise=DEFAULT_NOISE).rollout(scenarios[4], np.random.default_rng(4))
    dob = DisturbanceObserver()
    x, u = dob._signals(rec.q, rec.qd, rec.tau_joint, rec.wrench_mount)
    for i in range(0, len(rec.q), 7):
        xi, ui = dob.sample_signals(rec.q[i], rec.qd[i], rec.tau_joint[i],
                                     rec.wrench_mount[i])
        np.testing.assert_allclose(xi, x[i], rtol=0, atol=1e-12 * (1 + np.abs(x[i]).max()))
        np.testing.assert_allclose(ui, u[i], rtol=0, atol=1e-12 * (1 + np.abs(u[i]).max()))
