"""Scenarios follow the paper's dataset section; the simulator holds the arm and applies them."""

from __future__ import annotations

import numpy as np
import pytest

from cdm_ros.constants import FORCE_MAGNITUDE_RANGE_N, FRICTION_MU, SECOND_CONTACT_STEP
from cdm_ros.dataset.generate import trajectory_rng
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.loaders import joint_has_stop
from cdm_ros.robot.surface import robot_surface, to_base
from cdm_ros.sim.scenario import (
    JOINT_STOP_MARGIN_RAD,
    ONSET_MAX_STEP,
    ScenarioSampler,
    friction_cone_direction,
)
from cdm_ros.sim.sensors import DEFAULT_NOISE, NOISE_FREE
from cdm_ros.sim.simulator import Simulator, contact_truth


@pytest.fixture(scope="module")
def sampler() -> ScenarioSampler:
    return ScenarioSampler()


@pytest.fixture(scope="module")
def scenarios(sampler):
    rng = np.random.default_rng(11)
    return [sampler.sample(rng) for _ in range(40)]


def test_friction_cone_directions_stay_inside_the_cone():
    rng = np.random.default_rng(0)
    inward = np.array([0.0, 0.6, -0.8])
    d = np.array([friction_cone_direction(inward, FRICTION_MU, rng) for _ in range(2000)])
    cos = d @ inward
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert cos.min() >= 1 / np.sqrt(1 + FRICTION_MU**2) - 1e-12
    assert cos.min() < 0.91  # the cone is filled, not just its axis


def test_scenarios_have_valid_configurations_and_contacts(sampler, scenarios):
    surface = robot_surface()
    kin = Kinematics()
    lo, hi = FORCE_MAGNITUDE_RANGE_N
    for sc in scenarios:
        assert np.all(sc.q0 >= sampler.limits[:, 0]) and np.all(sc.q0 <= sampler.limits[:, 1])
        assert len(sc.contacts) in (1, 2)
        assert len({c.link for c in sc.contacts}) == len(sc.contacts)  # one per link
        assert [c.start_step for c in sc.contacts] == [0, SECOND_CONTACT_STEP][: len(sc.contacts)]
        kin.update(sc.q0)
        pos, rot = kin.link_poses()
        for c in sc.contacts:
            d, _, _ = surface.signed_distance_link(c.link, c.point_link[None])
            assert abs(d[0]) < 1e-9  # on the link's surface
            assert lo <= np.linalg.norm(c.force_base) <= hi
            inward = -(rot[c.link] @ c.normal_link)
            cos = inward @ c.force_base / np.linalg.norm(c.force_base)
            assert cos >= 1 / np.sqrt(1 + FRICTION_MU**2) - 1e-9  # pushes, inside the cone
            p_base = to_base(np.array([c.link]), c.point_link[None], pos, rot)
            dist, _, _ = surface.signed_distance_base(p_base, pos, rot)
            assert np.all(np.delete(dist[0], c.link) > 0)  # not inside another link


def test_configurations_keep_the_joints_off_their_stops_and_other_draws_unchanged(sampler):
    """Every q0 keeps the joints with stops JOINT_STOP_MARGIN_RAD from them; a draw that
    was clear of the stops is the draw it was without the margin. Held-out seed 1001,
    trajectory 166 drew joint 4 at its stop; its neighbours drew clear of them."""
    plain = ScenarioSampler(stop_margin_rad=0.0)
    stops, limits = joint_has_stop(), sampler.limits
    assert stops.tolist() == [False, True, False, True, False, True, False]

    def stop_gap(q: np.ndarray) -> float:
        return float(np.minimum(q - limits[:, 0], limits[:, 1] - q)[stops].min())

    changed = 0
    for index in range(160, 172):
        q = sampler.sample_configuration(trajectory_rng(1001, index))
        q_plain = plain.sample_configuration(trajectory_rng(1001, index))
        assert stop_gap(q) >= JOINT_STOP_MARGIN_RAD
        if stop_gap(q_plain) >= JOINT_STOP_MARGIN_RAD:
            assert np.array_equal(q, q_plain)
        else:
            changed += 1
            assert not np.array_equal(q, q_plain)
    assert changed == 1  # trajectory 166


def test_some_scenarios_stay_single_contact(scenarios):
    n_single = sum(len(sc.contacts) == 1 for sc in scenarios)
    assert 0 < n_single < len(scenarios)


def test_scenarios_are_deterministic_by_seed(sampler):
    a = sampler.sample(np.random.default_rng([3, 7]))
    b = sampler.sample(np.random.default_rng([3, 7]))
    assert np.array_equal(a.q0, b.q0)
    assert all(np.array_equal(x.force_base, y.force_base) for x, y in zip(a.contacts, b.contacts))


def test_onset_fraction_delays_the_first_contact_and_zero_is_the_default():
    """With onsets, contact 1 begins in 1..ONSET_MAX_STEP (contact 2 still at 150);
    onset_fraction 0 draws exactly the default sampler's scenarios, contact 1 at 0."""
    delayed = ScenarioSampler(onset_fraction=1.0)
    rng = np.random.default_rng(4)
    for sc in (delayed.sample(rng) for _ in range(6)):
        assert 1 <= sc.contacts[0].start_step <= ONSET_MAX_STEP
        assert all(c.start_step == SECOND_CONTACT_STEP for c in sc.contacts[1:])
    plain, zero = ScenarioSampler(), ScenarioSampler(onset_fraction=0.0)
    a, b = plain.sample(np.random.default_rng(9)), zero.sample(np.random.default_rng(9))
    assert np.array_equal(a.q0, b.q0) and len(a.contacts) == len(b.contacts)
    for x, y in zip(a.contacts, b.contacts):
        assert x.link == y.link and x.start_step == y.start_step == (0 if x is a.contacts[0]
                                                                     else SECOND_CONTACT_STEP)
        assert np.array_equal(x.point_link, y.point_link)
        assert np.array_equal(x.force_base, y.force_base)
    with pytest.raises(ValueError, match="onset_fraction"):
        ScenarioSampler(onset_fraction=1.5)


def test_impedance_controller_holds_the_arm_and_contacts_act(scenarios):
    sim = Simulator(noise=NOISE_FREE)
    kin = Kinematics()
    sc = next(s for s in scenarios if len(s.contacts) == 2)
    rec = sim.rollout(sc, np.random.default_rng(0))
    assert rec.q.shape == (300, 7) and rec.tau_joint.shape == (300, 7)
    assert np.abs(rec.q - sc.q0).max() < 0.05  # held: a push deflects by at most a few 0.01 rad
    assert not rec.active[:SECOND_CONTACT_STEP, 1].any()
    assert rec.active[SECOND_CONTACT_STEP:, 1].all()
    links, _, _, forces = contact_truth(rec, 299, kin)
    assert len(links) == 2 and np.allclose(forces[0], sc.contacts[0].force_base)
    # Once the arm has settled, the mount balances the arm's weight and both pushes.
    settled = sim.rollout(sc, np.random.default_rng(0), steps=1500)
    mass = sum(inertia.mass for inertia in kin.model.inertias)
    expected = mass * np.array([0.0, 0.0, 9.81]) - forces.sum(axis=0)
    assert np.linalg.norm(settled.wrench_mount[-1, :3] - expected) < 1e-3


def test_sensor_noise_has_the_documented_sigma(scenarios):
    quiet = Simulator(noise=NOISE_FREE).rollout(scenarios[0], np.random.default_rng(0))
    noisy = Simulator(noise=DEFAULT_NOISE).rollout(scenarios[0], np.random.default_rng(0))
    diff_tau = noisy.tau_joint - quiet.tau_joint
    diff_f = noisy.wrench_mount[:, :3] - quiet.wrench_mount[:, :3]
    assert abs(diff_tau.std() / DEFAULT_NOISE.joint_torque_nm - 1) < 0.1
    assert abs(diff_f.std() / DEFAULT_NOISE.base_force_n - 1) < 0.15
