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
