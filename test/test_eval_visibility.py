"""What the DOB has seen of a contact that just began (cdm_ros.eval.visibility)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cdm_ros.constants import SECOND_CONTACT_STEP
from cdm_ros.dataset.validate import observer_noise_sigma
from cdm_ros.estimation.dob import DisturbanceObserver
from cdm_ros.eval.visibility import VISIBLE_SNR, all_visible, contact_snr, seen_share
from cdm_ros.robot.contact_wrench import contact_wrench
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.sim.scenario import Scenario, ScenarioSampler
from cdm_ros.sim.sensors import NOISE_FREE
from cdm_ros.sim.simulator import Simulator, contact_truth


def test_seen_share_is_zero_at_onset_and_grows_to_one():
    share = seen_share(np.array([0, 1, 2, 10, 100]))[:, 0]
    assert share[0] == 0.0
    assert np.allclose(share[1:3], [0.1, 0.19])
    assert np.all(np.diff(share) > 0) and share[-1] > 0.9999


def test_the_observer_output_after_an_onset_is_at_most_the_seen_share_of_the_wrench():
    """Noise-free: the DOB's increment k samples after contact 2 begins is none of its
    wrench at k = 0, and its component along the wrench is 75-100 % of phi(k) (the arm's
    own response takes a little), on the joint and the base channels alike."""
    sampler, kin = ScenarioSampler(), Kinematics()
    rng = np.random.default_rng(5)
    sc = next(s for s in (sampler.sample(rng) for _ in range(20)) if len(s.contacts) == 2)
    rec = Simulator(noise=NOISE_FREE).rollout(sc, np.random.default_rng(0))
    w_hat = DisturbanceObserver().run(rec.q, rec.qd, rec.tau_joint, rec.wrench_mount)
    start = sc.contacts[1].start_step
    assert start == SECOND_CONTACT_STEP
    for k in range(8):
        links, points, _, forces = contact_truth(rec, start + k, kin)
        w2 = contact_wrench(kin, links[1:], points[1:], forces[1:])
        increment = w_hat[start + k] - w_hat[start - 1]
        phi = seen_share([k])[0, 0]
        for part in (slice(0, 7), slice(7, 13)):
            along = increment[part] @ w2[part] / (w2[part] @ w2[part])
            assert 0.75 * phi - 1e-6 <= along <= phi + 1e-6, (k, along, phi)


def test_a_contact_begun_at_the_last_sample_is_invisible_and_one_begun_long_ago_visible():
    sampler, kin = ScenarioSampler(), Kinematics()
    sc = sampler.sample(np.random.default_rng(3))
    contact = replace(sc.contacts[0], start_step=0)
    rec = Simulator(noise=NOISE_FREE).rollout(Scenario(sc.q0, (contact,)),
                                              np.random.default_rng(0))
    links, points, _, forces = contact_truth(rec, 100, kin)
    sigma = observer_noise_sigma()
    snr = [contact_snr(kin, links, points, forces, np.array([age]), sigma)[0]
           for age in (0, 1, 60)]
    assert snr[0] == 0.0 and not all_visible([snr[0]])
    assert snr[2] > VISIBLE_SNR and all_visible([snr[2]])
    assert snr[0] < snr[1] < snr[2]
