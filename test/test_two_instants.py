"""Pairs refined against a window's oldest and newest samples (inference/two_instants.py)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from cdm_ros.inference.surface_refiner import SurfaceRefiner
from cdm_ros.inference.two_instants import refine_two_instants
from cdm_ros.robot.contact_wrench import contact_wrench
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import robot_surface, to_base
from cdm_ros.sim.scenario import ScenarioSampler

RISE = 0.4
"""The second contact's force at the oldest sample, as a share of its newest (its DOB
estimate still rising)."""


def _two_instant_case(seed: int, motion_rad: float = 0.02):
    """Two contacts 1-3 links apart on smooth shell, fixed on their links while the robot
    moves motion_rad on every joint between the oldest sample (q_old) and the newest
    (q_new); forces fixed in base_link, the second's at RISE of it at the oldest.
    Noise-free wrenches. Returns (kin at q_new, q_old, q_new, links (2,), points at q_new
    (2, 3), normals (2, 3), forces (2, 3), w_old, w_new)."""
    sampler, surface, kin = ScenarioSampler(), robot_surface(), Kinematics()
    rng = np.random.default_rng(seed)
    while True:
        sc = sampler.sample(rng)
        if len(sc.contacts) == 2 and 1 <= abs(sc.contacts[0].link - sc.contacts[1].link) <= 3 \
                and all(surface.is_smooth(c.link, c.point_link[None])[0] for c in sc.contacts):
            break
    links = np.array([c.link for c in sc.contacts])
    local = np.array([c.point_link for c in sc.contacts])
    normals_link = np.array([c.normal_link for c in sc.contacts])
    forces = np.array([c.force_base for c in sc.contacts], dtype=float)
    q_old = np.asarray(sc.q0, float)
    q_new = q_old + motion_rad
    kin.update(q_old)
    pos, rot = kin.link_poses()
    w_old = contact_wrench(kin, links, to_base(links, local, pos, rot),
                           forces * np.array([[1.0], [RISE]]))
    kin.update(q_new)
    pos, rot = kin.link_poses()
    points = to_base(links, local, pos, rot)
    normals = to_base(links, normals_link, pos, rot, points=False)
    w_new = contact_wrench(kin, links, points, forces)
    return kin, q_old, q_new, links, points, normals, forces, w_old, w_new


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_true_pair_explains_both_instants_with_the_second_force_still_rising(seed):
    """Cost ~0 (noise alone would give ~26), the rise's scale and the forces recovered."""
    kin, q_old, q_new, links, points, normals, forces, w_old, w_new = _two_instant_case(seed)
    fit = refine_two_instants(SurfaceRefiner(), kin, w_old, q_old, w_new, q_new,
                              links[None], points[None], normals[None])
    assert fit.cost[0] < 1e-4
    assert np.allclose(fit.scales[0], [1.0, RISE], atol=1e-3)
    assert np.allclose(fit.forces_base[0], forces, atol=1e-2)
    assert np.allclose(fit.points_base[0], points, atol=1e-4)
    assert np.allclose(kin.q, q_new)  # the kinematics is left at the newest q


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_pair_started_a_cm_off_slides_back_to_both_contacts(seed):
    """Both points started 1 cm off along the surface: refined against both instants they
    end within 2 mm of the contacts (median over 8 starts), the cost far below the
    start's."""
    kin, q_old, q_new, links, points, normals, _, w_old, w_new = _two_instant_case(seed)
    refiner = SurfaceRefiner()
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(8, 2, 3))
    d -= (d * normals[None]).sum(2, keepdims=True) * normals[None]
    start = points[None] + 0.01 * d / np.linalg.norm(d, axis=2, keepdims=True)
    pos, rot = kin.link_poses()
    start, start_n = refiner.project(np.tile(links, 8), start.reshape(-1, 3), pos, rot)
    first = refine_two_instants(refiner, kin, w_old, q_old, w_new, q_new,
                                np.tile(links, (8, 1)), start.reshape(8, 2, 3),
                                start_n.reshape(8, 2, 3), iterations=0)
    fit = refine_two_instants(refiner, kin, w_old, q_old, w_new, q_new,
                              np.tile(links, (8, 1)), start.reshape(8, 2, 3),
                              start_n.reshape(8, 2, 3), iterations=12)
    err = np.linalg.norm(fit.points_base - points[None], axis=2).max(1)
    assert np.median(err) < 2e-3
    assert np.all(fit.cost <= first.cost)
    assert np.median(fit.cost) < 1e-2 * np.median(first.cost)


def test_a_passed_deadline_leaves_the_points_where_they_started():
    kin, q_old, q_new, links, points, normals, _, w_old, w_new = _two_instant_case(1)
    start = points + np.array([[0.0, 0.0, 0.003], [0.0, 0.0, 0.0]])
    fit = refine_two_instants(SurfaceRefiner(), kin, w_old, q_old, w_new, q_new,
                              links[None], start[None], normals[None],
                              deadline_s=time.perf_counter() - 1.0)
    assert np.array_equal(fit.points_base[0], start)
    assert np.allclose(kin.q, q_new)
