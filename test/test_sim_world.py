"""Simulated worlds: the clean world is unchanged, each gap does what it says and only that."""

from __future__ import annotations

import numpy as np
import pytest

from cdm_ros.constants import FRICTION_MU, SIM_DT
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.sim.scenario import ScenarioSampler
from cdm_ros.sim.simulator import Simulator, contact_truth
from cdm_ros.sim.world import (
    CLEAN,
    WORLDS,
    draw_model_perturbation,
    force_profile,
    parse_world_mix,
    sensor_offsets,
    world_by_name,
    world_of_trajectory,
    world_rng,
)

STEPS = 200


@pytest.fixture(scope="module")
def scenario():
    return ScenarioSampler(single_fraction=0.0).sample(np.random.default_rng(11))


def test_the_clean_world_is_the_default_and_draws_nothing_extra(scenario) -> None:
    a, b = np.random.default_rng([3, 4]), np.random.default_rng([3, 4])
    rec_default = Simulator().rollout(scenario, a, steps=STEPS)
    rec_clean = Simulator(world=CLEAN).rollout(scenario, b, steps=STEPS)
    np.testing.assert_array_equal(rec_default.tau_joint, rec_clean.tau_joint)
    np.testing.assert_array_equal(rec_default.wrench_mount, rec_clean.wrench_mount)
    assert a.random() == b.random()  # both streams at the same place
    # A constant force while active, zero before.
    for i, c in enumerate(scenario.contacts):
        np.testing.assert_array_equal(rec_clean.forces[c.start_step:, i],
                                      np.broadcast_to(c.force_base, (STEPS - c.start_step, 3)))
        assert not rec_clean.forces[:c.start_step, i].any()


def test_world_rng_leaves_the_trajectory_stream_alone() -> None:
    a, b = np.random.default_rng([5, 6]), np.random.default_rng([5, 6])
    w1, w2 = world_rng(a), world_rng(a)
    assert w1.random() == w2.random()  # derived, not drawn
    assert a.random() == b.random()


def test_varying_forces_ramp_in_drift_within_bounds_and_stay_in_the_cone() -> None:
    world = WORLDS["varying_force"]
    rng = np.random.default_rng(0)
    inward = np.array([0.0, 0.0, 1.0])
    for _ in range(50):
        f0 = 18.0 * np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
        start = int(rng.integers(0, 60))
        f = force_profile(world, f0, inward, start, 300, rng)
        assert not f[:start].any()
        magnitude = np.linalg.norm(f[start:], axis=1)
        settled = magnitude[round(0.05 / SIM_DT):]
        assert np.all(settled <= 1.3 * 18.0 + 1e-9) and np.all(settled >= 0.7 * 18.0 - 1e-9)
        assert magnitude[0] < 0.11 * 1.3 * 18.0  # a ramp of >= 10 ms, not a step
        cos = (f[start:] @ inward) / magnitude
        assert np.all(cos >= 1.0 / np.sqrt(1 + FRICTION_MU**2) - 1e-9)
        angle = np.degrees(np.arccos(np.clip(f[start:] @ f0 / (magnitude * 18.0), -1, 1)))
        assert angle.max() <= 15.0 + 1e-6
        assert np.ptp(settled) > 0.5  # it does vary


def test_contact_truth_reports_the_force_of_that_sample(scenario) -> None:
    sim = Simulator(world=WORLDS["varying_force"])
    rec = sim.rollout(scenario, np.random.default_rng([7, 8]), steps=STEPS)
    kin = Kinematics()
    for step in (70, 199):
        _, _, _, forces = contact_truth(rec, step, kin)
        np.testing.assert_array_equal(forces, rec.forces[step, rec.active[step]])
    assert not np.allclose(rec.forces[70, 0], rec.forces[199, 0])


def test_model_error_is_bounded_and_the_model_is_restored_after_a_rollout(scenario) -> None:
    world = WORLDS["model_error"]
    p = draw_model_perturbation(world, np.random.default_rng(1))
    assert np.all(np.abs(p.mass_scale - 1.0) <= 0.05)
    assert np.all(np.linalg.norm(p.com_offset_m, axis=1) <= 0.005)
    sim = Simulator(world=world)
    before = (sim.model.body_mass.copy(), sim.model.body_ipos.copy())
    perturbed = sim.rollout(scenario, np.random.default_rng([1, 2]), steps=STEPS)
    np.testing.assert_array_equal(sim.model.body_mass, before[0])
    np.testing.assert_array_equal(sim.model.body_ipos, before[1])
    clean = Simulator().rollout(scenario, np.random.default_rng([1, 2]), steps=STEPS)
    # Same noise stream, another robot: the readings differ beyond the noise.
    assert np.abs(perturbed.wrench_mount[:, :3] - clean.wrench_mount[:, :3]).mean() > 0.05


def test_sensor_offsets_are_constant_on_the_joints_and_drift_on_the_base() -> None:
    world = WORLDS["sensor_offsets"]
    tau, ft = sensor_offsets(world, 300, np.random.default_rng(2))
    assert np.all(tau == tau[0]) and np.all(np.abs(tau[0]) <= 0.3)
    assert not np.allclose(ft[0], ft[-1])
    starts = np.array([sensor_offsets(world, 2, np.random.default_rng(k))[1][0]
                       for k in range(400)])
    assert starts[:, :3].std() == pytest.approx(0.5, rel=0.15)
    assert starts[:, 3:].std() == pytest.approx(0.025, rel=0.15)


def test_unknown_world_names_are_refused_with_the_list() -> None:
    with pytest.raises(ValueError, match="varying_force"):
        world_by_name("windy")
    assert all(WORLDS[name].is_clean == (name == "clean") for name in WORLDS)


def test_a_world_mix_gives_each_trajectory_one_world_in_its_share() -> None:
    mix = parse_world_mix("clean:3,all_gaps:1")
    assert mix == {"clean": 0.75, "all_gaps": 0.25}
    drawn = [world_of_trajectory(mix, 0, j) for j in range(2000)]
    assert abs(drawn.count("all_gaps") / 2000 - 0.25) < 0.04
    assert drawn == [world_of_trajectory(mix, 0, j) for j in range(2000)]  # deterministic
    assert {world_of_trajectory({"model_error": 1.0}, 0, j) for j in range(50)} == {
        "model_error"}


@pytest.mark.parametrize("spec, says", [("clean:2,windy:1", "windy"), ("clean:x", "bad weight"),
                                        ("clean:0", "positive"), ("clean,clean", "twice")])
def test_a_bad_world_mix_is_refused_saying_why(spec: str, says: str) -> None:
    with pytest.raises(ValueError, match=says):
        parse_world_mix(spec)
