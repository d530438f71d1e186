"""A single contact's line of action and where it enters the surface
(cdm_ros/inference/line_of_action.py, RobotSurface.line_crossings)."""

from __future__ import annotations

import numpy as np
import pytest

from cdm_ros.inference.engine import ContactEstimate
from cdm_ros.inference.line_of_action import (
    MIN_FORCE_N,
    base_line,
    pushing_entries,
    rival_contacts,
)
from cdm_ros.inference.refinement import LINE_PICK, Refinement
from cdm_ros.robot.contact_wrench import contact_wrench
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import robot_surface
from cdm_ros.sensor_noise import DEFAULT_NOISE
from cdm_ros.sim.scenario import ScenarioSampler

AMBIGUOUS_SEED = 12
"""A scenario whose contact 1 (on the bracelet link) has a second entry 7.3 cm along its
line of action, on the same link, with the force inside its friction cone."""


def _contact(seed: int):
    sc = ScenarioSampler().sample(np.random.default_rng(seed))
    kin = Kinematics()
    links, points, normals, forces = sc.contacts_base(kin)
    return sc, kin, int(links[0]), points[0], normals[0], forces[0]


def _brute_force_crossings(surface, link, origin, direction, half_length):
    """Every face of the link tested (no k-d tree): t of the crossings, ascending."""
    mesh = surface.meshes[link]
    tri = mesh.vertices[mesh.faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(direction, e2)
    det = np.einsum("fi,fi->f", e1, p)
    s = origin - tri[:, 0]
    u = np.einsum("fi,fi->f", s, p) / det
    qv = np.cross(s, e1)
    v = (qv @ direction) / det
    t = np.einsum("fi,fi->f", e2, qv) / det
    hit = (u >= 0) & (v >= 0) & (u + v <= 1) & (np.abs(t) <= half_length)
    return np.sort(t[hit])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_line_crossings_finds_every_face_the_segment_crosses(seed):
    surface, rng = robot_surface(), np.random.default_rng(seed)
    links, on_surface, _ = surface.sample(3 * surface.n_links, rng,
                                          np.repeat(np.arange(surface.n_links), 3))
    for link, origin in zip(links, on_surface):  # a line through a point of the shell
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        t, faces = surface.line_crossings(link, origin, direction, 0.5)
        expected = _brute_force_crossings(surface, link, origin, direction, 0.5)
        assert len(t) >= 1 and np.abs(t).min() < 1e-9  # it crosses there, and elsewhere
        np.testing.assert_allclose(t, expected, atol=1e-12)
        assert np.all(np.diff(t) >= 0) and len(faces) == len(t)


def test_line_crossings_is_empty_for_a_segment_that_misses_the_link():
    surface = robot_surface()
    far = surface.meshes[3].vertices.max(0) + 1.0
    t, faces = surface.line_crossings(3, far, np.array([1.0, 0.0, 0.0]), 0.3)
    assert len(t) == 0 and len(faces) == 0


@pytest.mark.parametrize("seed", [0, 3, 7, 11])
def test_base_line_of_a_contact_passes_through_it_along_its_force(seed):
    _sc, kin, link, point, _, force = _contact(seed)
    w = contact_wrench(kin, np.array([link]), point[None], force[None])
    foot, direction = base_line(w)
    np.testing.assert_allclose(direction, force / np.linalg.norm(force), atol=1e-12)
    off = point - foot
    assert np.linalg.norm(off - (off @ direction) * direction) < 1e-9
    assert abs(foot @ direction) < 1e-9  # the foot of the perpendicular from the origin
    assert base_line(w * (0.5 * MIN_FORCE_N / np.linalg.norm(force))) is None


@pytest.mark.parametrize("seed", [0, 3, 7, 11, AMBIGUOUS_SEED])
def test_pushing_entries_include_the_contact_and_only_pushing_points_on_the_line(seed):
    _sc, kin, link, point, _, force = _contact(seed)
    pos, rot = kin.link_poses()
    w = contact_wrench(kin, np.array([link]), point[None], force[None])
    links, points, normals = pushing_entries(robot_surface(), pos, rot, *base_line(w))
    at_contact = np.linalg.norm(points - point, axis=1) < 1e-6
    assert at_contact.any() and np.all(links[at_contact] == link)
    direction = force / np.linalg.norm(force)
    assert np.all(normals @ direction < 0)  # the force pushes into every entry
    foot = base_line(w)[0]
    off = points - foot
    assert np.abs(np.linalg.norm(off - (off @ direction)[:, None] * direction, axis=1)
                  ).max() < 1e-9
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)


def test_a_second_entry_on_the_same_link_is_a_rival_that_explains_the_wrench_exactly():
    _sc, kin, link, point, _, force = _contact(AMBIGUOUS_SEED)
    sigma = DEFAULT_NOISE.sigma_wrench()
    links, points = rival_contacts(kin, robot_surface(), link, point, force, sigma)
    assert len(links) == 1 and links[0] == link
    assert 0.06 < np.linalg.norm(points[0] - point) < 0.09
    w_true = contact_wrench(kin, np.array([link]), point[None], force[None])
    w_rival = contact_wrench(kin, links, points, force[None])
    np.testing.assert_allclose(w_rival, w_true, atol=1e-9)  # not identifiable at all
    for seed in (0, 3, 7):  # most contacts have no rival
        _, kin_s, link_s, point_s, _, force_s = _contact(seed)
        assert len(rival_contacts(kin_s, robot_surface(), link_s, point_s, force_s,
                                  sigma)[0]) == 0


def test_refinement_publishes_both_places_a_force_cannot_tell_apart():
    """The samples all near the contact, none near its rival 7.3 cm along the line of
    action: the line's entries put the rival in the published cloud too (multi-modality
    kept where the physics cannot decide), and the estimate stays single."""
    sc, kin, link, point, _, force = _contact(AMBIGUOUS_SEED)
    _, rivals = rival_contacts(kin, robot_surface(), link, point, force,
                               DEFAULT_NOISE.sigma_wrench())
    samples = point + np.random.default_rng(0).normal(0, 0.004, (64, 3))
    est = ContactEstimate(samples, 1, 0.1, point[None].copy(), False, 0.0)
    w = contact_wrench(kin, np.array([link]), point[None], force[None])
    out = Refinement()(est, sc.q0, w)
    assert out.n_contacts == 1
    assert np.linalg.norm(out.cloud_base - rivals[0], axis=1).min() < 1e-3
    assert np.linalg.norm(out.cloud_base - point, axis=1).min() < 1e-3
    assert (out.source_indices == LINE_PICK).any()
    without = Refinement(line_search=False)(est, sc.q0, w)
    assert np.linalg.norm(without.cloud_base - rivals[0], axis=1).min() > 0.03


def test_nearby_normals_are_those_of_the_faces_around_a_point():
    """At a point on the shell: k unit normals, the contact's own face's among them;
    faces beyond the radius give the nearest face's normal instead."""
    _, kin, link, point, normal, _ = _contact(1)
    pos, rot = kin.link_poses()
    surface = robot_surface()
    around = surface.nearby_normals_base(np.array([link]), point[None], pos, rot, 8, 0.005)
    assert around.shape == (1, 8, 3)
    np.testing.assert_allclose(np.linalg.norm(around, axis=2), 1.0, atol=1e-9)
    assert np.linalg.norm(around[0] - normal, axis=1).min() < 1e-9  # its own face's
    alone = surface.nearby_normals_base(np.array([link]), point[None], pos, rot, 8, 0.0)
    np.testing.assert_allclose(alone[0], np.broadcast_to(around[0, 0], (8, 3)), atol=1e-12)
