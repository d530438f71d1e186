"""Surface refinement converges to true contacts, keeps modes apart, stays on the surface."""

from __future__ import annotations

import numpy as np
import pytest

from cdm_ros.inference.surface_refiner import SurfaceRefiner
from cdm_ros.robot.contact_wrench import contact_wrench
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import robot_surface, to_base
from cdm_ros.sim.scenario import ScenarioSampler


@pytest.fixture(scope="module")
def cases():
    """Single contacts from real scenarios: (q, link, point_base, normal_base, force)."""
    sampler = ScenarioSampler()
    rng = np.random.default_rng(4)
    kin = Kinematics()
    out = []
    for _ in range(12):
        sc = sampler.sample(rng)
        c = sc.contacts[0]
        kin.update(sc.q0)
        pos, rot = kin.link_poses()
        point = to_base(np.array([c.link]), c.point_link[None], pos, rot)[0]
        normal = rot[c.link] @ c.normal_link
        out.append((sc.q0, c.link, point, normal, c.force_base))
    return out


def _offsets(normal: np.ndarray, n: int, radius: float, rng) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    d -= (d @ normal)[:, None] * normal
    return radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def test_converges_to_the_true_contact_from_2_cm_in_noise_free_data(cases):
    refiner, kin = SurfaceRefiner(), Kinematics()
    rng = np.random.default_rng(0)
    for q, link, point, normal, force in cases:
        kin.update(q)
        w = contact_wrench(kin, np.array([link]), point[None], force[None])
        start = point + _offsets(normal, 8, 0.02, rng)
        out = refiner.refine(kin, w, np.full((8, 1), link), start[:, None])
        err = np.linalg.norm(out.points_base[:, 0] - point, axis=1)
        assert np.median(err) < 1e-3
        assert np.allclose(out.forces_base[np.argmin(err), 0], force, atol=0.05)


def test_samples_never_leave_their_link_surface(cases):
    refiner, kin, surface = SurfaceRefiner(), Kinematics(), robot_surface()
    rng = np.random.default_rng(1)
    q, link, point, _, force = cases[0]
    kin.update(q)
    pos, rot = kin.link_poses()
    w = contact_wrench(kin, np.array([link]), point[None], force[None]) + rng.normal(0, 0.2, 13)
    start = point + rng.normal(0, 0.03, (16, 3))  # off the surface, some inside
    out = refiner.refine(kin, w, np.full((16, 1), link), start[:, None])
    local = (out.points_base[:, 0] - pos[link]) @ rot[link]
    d, _, _ = surface.signed_distance_link(link, local)
    assert np.abs(d).max() < 1e-9
    assert out.travel_m.max() <= refiner.max_travel_m + 0.02  # projection adds at most a bit


def _exit_point(surface, link, pos, rot, entry, direction):
    """Where the line entry + t * direction (t > 0) leaves the link again."""
    local = lambda p: (p - pos[link]) @ rot[link]  # noqa: E731
    ts = np.linspace(0.004, 0.25, 250)
    d, _, _ = surface.signed_distance_link(link, local(entry + ts[:, None] * direction))
    out = np.flatnonzero((d[:-1] < 0) & (d[1:] >= 0))
    if len(out) == 0:
        return None
    lo, hi = ts[out[0]], ts[out[0] + 1]
    for _ in range(40):
        mid = (lo + hi) / 2
        inside = surface.signed_distance_link(link, local(entry + mid * direction)[None])[0][0] < 0
        lo, hi = (mid, hi) if inside else (lo, mid)
    return entry + hi * direction


def test_both_modes_of_a_singular_case_survive(cases):
    """A force explains the same wrench from any point on its line of action on the same
    link: the entry point and the exit point are two exact solutions."""
    refiner, kin, surface = SurfaceRefiner(), Kinematics(), robot_surface()
    rng = np.random.default_rng(2)
    for q, link, point, normal, force in cases:
        kin.update(q)
        pos, rot = kin.link_poses()
        other = _exit_point(surface, link, pos, rot, point, force / np.linalg.norm(force))
        if other is None or np.linalg.norm(other - point) < 0.03:
            continue
        w = contact_wrench(kin, np.array([link]), point[None], force[None])
        w_other = contact_wrench(kin, np.array([link]), other[None], force[None])
        assert np.allclose(w, w_other, atol=1e-9)  # truly singular
        start = np.concatenate([point + _offsets(normal, 4, 0.01, rng),
                                other + rng.normal(0, 0.004, (4, 3))])
        out = refiner.refine(kin, w, np.full((8, 1), link), start[:, None])
        near_a = np.linalg.norm(out.points_base[:4, 0] - point, axis=1)
        near_b = np.linalg.norm(out.points_base[4:, 0] - other, axis=1)
        assert np.median(near_a) < 2e-3 and np.median(near_b) < 2e-3
        return
    pytest.fail("no case with a long enough line of action through its link")


def test_refines_identifiable_dual_contacts_jointly():
    """Two contacts on links a < b are only identifiable when the joints between them
    add enough equations: the base wrench (6) is shared, joints up to a repeat it, so
    b - a >= 4 joints are needed for the 4 point coordinates. Such a pair converges to
    the truth; any pair converges to a zero residual. (Where the shell is smooth around
    both contacts: at Kinova's sharp edges and rims see `RobotSurface.is_smooth`.)"""
    sampler = ScenarioSampler()
    rng = np.random.default_rng(9)
    kin, refiner = Kinematics(), SurfaceRefiner(iterations=12)
    surface = robot_surface()
    checked = 0
    while checked < 3:
        sc = sampler.sample(rng)
        if len(sc.contacts) < 2 or abs(sc.contacts[0].link - sc.contacts[1].link) < 4:
            continue
        if not all(surface.is_smooth(c.link, c.point_link[None])[0] for c in sc.contacts):
            continue  # near a sharp edge or rim the tangent-plane steps can stall (README)
        links, points, normals, forces = sc.contacts_base(kin)
        w = contact_wrench(kin, links, points, forces)
        start = points + np.stack([_offsets(n, 1, 0.015, rng)[0] for n in normals])
        out = refiner.refine(kin, w, links[None], start[None])
        assert out.residual[0] < 1e-3
        assert np.linalg.norm(out.points_base[0] - points, axis=1).max() < 1e-3
        checked += 1


def test_a_past_deadline_stops_the_iterations_and_keeps_the_projected_start():
    """Anytime: no iteration starts after the deadline; what comes back is the start,
    projected onto its link (a valid, if unrefined, estimate), and says so."""
    import time

    sampler, rng = ScenarioSampler(), np.random.default_rng(3)
    kin, refiner = Kinematics(), SurfaceRefiner(iterations=6)
    sc = sampler.sample(rng)
    links, points, _, forces = sc.contacts_base(kin)
    w = contact_wrench(kin, links[:1], points[:1], forces[:1])
    start = points[:1] + 0.01 * rng.normal(size=(1, 3))
    cut = refiner.refine(kin, w, links[None, :1], start[None], deadline_s=time.perf_counter())
    full = refiner.refine(kin, w, links[None, :1], start[None])
    assert cut.iterations == 0 and full.iterations == 6
    projected, _ = refiner.project(links[:1], start, *kin.link_poses())
    np.testing.assert_allclose(cut.points_base[0], projected, atol=1e-12)
    assert full.residual[0] < cut.residual[0]


def test_grid_costs_equal_the_two_contact_least_squares_of_every_pair():
    """The pair search's costs and forces (one broadcast grid over first x second) are
    the squared noise-weighted residuals and forces of `solve_forces` with n_c = 2, pair
    by pair."""
    kin, refiner = Kinematics(), SurfaceRefiner()
    rng = np.random.default_rng(7)
    sc = ScenarioSampler().sample(rng)
    kin.update(sc.q0)
    pos, rot = kin.link_poses()
    links, local, _ = robot_surface().sample(40, rng)
    points = to_base(links, local, pos, rot)
    w_hat = contact_wrench(kin, links[[3, 17]], points[[3, 17]], rng.normal(0, 8, (2, 3)))
    w_hat = w_hat + rng.normal(0, 0.05, w_hat.shape)
    firsts = np.array([3, 0, 11])
    fit = refiner.grid_costs(kin, w_hat, links, points, firsts)
    grid = fit.cost
    assert grid.shape == (3, 40) and fit.f1.shape == fit.f2.shape == (3, 40, 3)
    second = np.arange(40)
    for f, first in enumerate(firsts):
        other = second[second != first]
        pair_links = np.stack([np.full(len(other), links[first]), links[other]], axis=1)
        pair_points = np.stack([np.broadcast_to(points[first], (len(other), 3)),
                                points[other]], axis=1)
        a_w, _, resid = refiner.solve_forces(kin, w_hat, pair_links, pair_points)
        np.testing.assert_allclose(grid[f, other], (resid**2).sum(1), rtol=1e-6, atol=1e-9)
        # the grid's forces are least-squares forces: they reach that minimal cost
        both = np.concatenate([fit.f1[f, other], fit.f2[f, other]], axis=1)  # (K, 6)
        explained = w_hat / refiner.sigma - (a_w @ both[..., None])[..., 0]
        np.testing.assert_allclose((explained**2).sum(1), grid[f, other], rtol=1e-6,
                                   atol=1e-9)
    row = np.where(second == 3, np.inf, grid[0])
    assert np.argmin(row) == 17 and row[17] < 0.1 * np.median(row)  # the true pair
