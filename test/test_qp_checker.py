"""The QP checker of eq. (2): what it proves about true, wrong and ambiguous contacts.

Cases come from the scenario sampler (realistic configurations, contact points and
friction-cone forces), the simulator + DOB (the estimate the runtime sees), or eq. (1)
plus Gaussian noise at the DOB's output level.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import nnls

from cdm_ros.bench.qp import DOB_ATTENUATION
from cdm_ros.estimation.dob import DisturbanceObserver
from cdm_ros.qp.checker import QPChecker, noise_weights
from cdm_ros.qp.friction_cone import contact_frame, in_cone, pyramid
from cdm_ros.qp.projection import SurfaceContacts, SurfaceProjector, outward_normals
from cdm_ros.robot.contact_wrench import contact_wrench, wrench_matrices
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import robot_surface, to_base
from cdm_ros.sim.scenario import ScenarioSampler
from cdm_ros.sim.sensors import DEFAULT_NOISE, NOISE_FREE
from cdm_ros.sim.simulator import Simulator, contact_truth

SIGMA_DOB = DEFAULT_NOISE.sigma_wrench() * DOB_ATTENUATION


@pytest.fixture(scope="module")
def sampler() -> ScenarioSampler:
    return ScenarioSampler()


@pytest.fixture(scope="module")
def checker() -> QPChecker:
    return QPChecker()


def true_contacts(kin: Kinematics, scenario) -> tuple[SurfaceContacts, np.ndarray]:
    """The scenario's contacts at q0 (base_link) and their forces (n, 3)."""
    kin.update(scenario.q0)
    pos, rot = kin.link_poses()
    c = scenario.contacts
    links = np.array([x.link for x in c])
    points = to_base(links, np.array([x.point_link for x in c]), pos, rot)
    normals = to_base(links, np.array([x.normal_link for x in c]), pos, rot, points=False)
    return (SurfaceContacts(points, links, normals, np.zeros(len(c))),
            np.array([x.force_base for x in c]))


def scenarios(sampler: ScenarioSampler, n: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    return [sampler.sample(rng) for _ in range(n)]


# --- building blocks ---------------------------------------------------------------


def test_pyramid_edges_and_facets_describe_the_same_inscribed_cone() -> None:
    rng = np.random.default_rng(1)
    normals = rng.normal(size=(50, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    frames = contact_frame(normals)
    np.testing.assert_allclose(frames @ np.swapaxes(frames, 1, 2),
                               np.broadcast_to(np.eye(3), (50, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-12)
    edges, facets = pyramid(normals, mu=0.5, m=8)
    np.testing.assert_allclose(np.sum(edges * normals[:, None], axis=2), 1.0, atol=1e-12)
    side = facets @ np.swapaxes(edges, 1, 2)  # (50, m facets, m edges)
    assert side.min() > -1e-12  # every edge inside every facet...
    for j in range(8):  # ...and on the two facets it bounds
        np.testing.assert_allclose(side[:, j, j], 0.0, atol=1e-12)
        np.testing.assert_allclose(side[:, j, (j + 1) % 8], 0.0, atol=1e-12)
    # A random force is inside the facets iff it is a non-negative edge combination.
    forces = rng.normal(size=(50, 3)) + 2.0 * normals
    inside = in_cone(forces, normals)
    for f, e, ok in zip(forces, edges, inside):
        assert (nnls(e.T, f)[1] < 1e-9) == ok
    assert 5 < inside.sum() < 45
    # Within the real cone of half-angle atan(mu) but outside the pyramid: the sliver.
    t1, n = frames[0, 1], normals[0]
    mid = np.cos(np.pi / 8) * t1 + np.sin(np.pi / 8) * frames[0, 2]  # between 2 edges
    assert not in_cone(n + 0.49 * mid, n)[0] and in_cone(n + 0.45 * mid, n)[0]
    with pytest.raises(ValueError):
        pyramid(normals, m=6)


def _project_exhaustive(surface, pos, rot, raw):
    """Reference: the exact distance to every one of the seven links, the nearest wins."""
    dist, closest, _ = surface.signed_distance_base(raw, pos, rot)
    links = np.argmin(np.abs(dist), axis=1)
    rows = np.arange(len(raw))
    return SurfaceContacts(closest[rows, links], links,
                           outward_normals(surface, pos, rot, links, raw),
                           np.abs(dist[rows, links]))


def test_fast_projection_equals_nearest_link_of_every_link() -> None:
    surface, kin, rng = robot_surface(), Kinematics(), np.random.default_rng(2)
    projector = SurfaceProjector(surface)
    for spread in (0.003, 0.03):
        kin.update(rng.uniform(-2.0, 2.0, 7))
        pos, rot = kin.link_poses()
        links, p_link, _ = surface.sample(2, rng)
        raw = (np.repeat(to_base(links, p_link, pos, rot), 12, axis=0)
               + rng.normal(0.0, spread, (24, 3)))
        fast, ref = projector.project(pos, rot, raw), _project_exhaustive(surface, pos, rot, raw)
        np.testing.assert_array_equal(fast.links, ref.links)
        np.testing.assert_allclose(fast.points, ref.points, atol=1e-12)
        np.testing.assert_allclose(fast.distance, ref.distance, atol=1e-12)
        np.testing.assert_allclose(fast.normals, ref.normals, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(raw - fast.points, axis=1), fast.distance,
                                   atol=1e-12)


# --- (a) true contacts ---------------------------------------------------------------


def test_true_contacts_explain_a_noise_free_eq1_wrench_exactly(sampler, checker) -> None:
    checked = 0
    for sc in scenarios(sampler, 10, seed=3):
        contacts, forces = true_contacts(checker.kin, sc)
        if not in_cone(forces, -contacts.normals).all():
            continue  # the sliver outside the inscribed pyramid: not exact by design
        w = contact_wrench(checker.kin, contacts.links, contacts.points, forces)
        # Two contacts can be ill-conditioned (small singular values of A = [A_1 A_2]):
        # ProxSuite's 1e-9 residual tolerance then leaves up to ~1e-5 N in the forces,
        # and next to nothing pins them down once sigma_min(A) ~ 1e-4 (two contacts on
        # adjacent links near their joint): there the forces are compared for the exact
        # solver only, the error for both.
        a = wrench_matrices(checker.kin, contacts.links, contacts.points)
        identifiable = np.linalg.svd(np.concatenate(list(a), axis=1),
                                     compute_uv=False).min() >= 1e-3
        checked += identifiable
        for solver, tol in (("auto", 1e-7), ("proxsuite", 1e-4)):
            checker.solver = solver
            r = checker.solve_contacts(sc.q0, w, contacts)
            assert r.error < 1e-6 and r.status == "solved"
            if solver == "auto" or identifiable:
                np.testing.assert_allclose(r.forces, forces, atol=tol)
    checker.solver = "auto"
    assert checked >= 6


def test_true_contacts_score_at_the_noise_floor_of_the_simulated_dob(sampler) -> None:
    """With realistic noise, the true contacts leave no more than the noise itself
    (the true force is feasible), and the noise-free simulation gives back the true
    forces within 5 %."""
    noisy, clean = Simulator(noise=DEFAULT_NOISE), Simulator(noise=NOISE_FREE)
    dob, checker = DisturbanceObserver(), QPChecker()
    rng = np.random.default_rng(4)
    tested = 0
    for sc in scenarios(sampler, 8, seed=5):
        for sim in (noisy, clean):
            rec = sim.rollout(sc, rng)
            w_hat = dob.run(rec.q, rec.qd, rec.tau_joint, rec.wrench_mount)[-1]
            step = len(rec.q) - 1
            links, points, normals, forces = contact_truth(rec, step, checker.kin)
            r = checker.solve(rec.q[step], w_hat, points, links, normals)
            floor = np.linalg.norm(w_hat - contact_wrench(checker.kin, links, points, forces))
            feasible = in_cone(forces, -normals).all()  # not in the pyramid's sliver
            if feasible:
                assert r.error <= floor + 1e-9
                tested += 1
            if not feasible:
                continue  # the pyramid cannot hold the true force: nothing more to check
            if sim is noisy:
                assert r.error < 0.2  # the paper's Table I QP errors are 0.4-1.0
            else:
                rel = np.linalg.norm(r.forces - forces, axis=1) / np.linalg.norm(forces, axis=1)
                assert rel.max() < 0.05, rel
    assert tested >= 10


def test_noise_weighted_residual_of_the_truth_is_chi_square(sampler) -> None:
    """W = diag(1/sigma^2): the minimised objective of the true contact under Gaussian
    noise is chi-square with 13 - 3 degrees of freedom (mean 10)."""
    checker = QPChecker(weights=noise_weights(SIGMA_DOB))
    rng = np.random.default_rng(6)
    objective = []
    for sc in scenarios(sampler, 25, seed=7):
        contacts, forces = true_contacts(checker.kin, sc)
        one = contacts.take([0])
        if not in_cone(forces[:1], -one.normals).all():
            continue  # outside the inscribed pyramid the truth is not feasible: no chi-square
        w = contact_wrench(checker.kin, one.links, one.points, forces[:1])
        for _ in range(8):
            r = checker.solve_contacts(sc.q0, w + rng.normal(size=13) * SIGMA_DOB, one)
            objective.append(r.objective)
    assert len(objective) >= 8 * 20
    assert 8.5 < np.mean(objective) < 11.5


# --- (b) (c) wrong contacts ----------------------------------------------------------


def test_a_point_moved_5cm_along_the_surface_scores_clearly_worse(sampler, checker) -> None:
    surface, rng = robot_surface(), np.random.default_rng(8)
    for sc in scenarios(sampler, 6, seed=9):
        contacts, forces = true_contacts(checker.kin, sc)
        one = contacts.take([0])
        w_hat = (contact_wrench(checker.kin, one.links, one.points, forces[:1])
                 + rng.normal(size=13) * SIGMA_DOB)
        truth = checker.solve_contacts(sc.q0, w_hat, one).error
        # Surface points of the same link, 4.5-5.5 cm from the true one.
        link = int(one.links[0])
        links, p_link, n_link = surface.sample(3000, rng, link_ids=np.full(3000, link))
        pos, rot = checker.kin.link_poses()
        p_base = to_base(links, p_link, pos, rot)
        far = np.abs(np.linalg.norm(p_base - one.points[0], axis=1) - 0.05) < 0.005
        moved = SurfaceContacts(p_base[far], links[far],
                                to_base(links[far], n_link[far], pos, rot, points=False),
                                np.zeros(far.sum()))
        assert far.sum() > 20
        scores = checker.score_single(sc.q0, w_hat, moved)
        floor = np.linalg.norm(w_hat - contact_wrench(checker.kin, one.links, one.points,
                                                      forces[:1]))
        assert scores.error.min() > 3.0 * max(truth, floor), (truth, scores.error.min())


def test_a_pulling_force_is_not_representable(sampler, checker) -> None:
    """W from -F at the true point: the cone only pushes, so almost nothing of W is
    explained (one contact; two contacts can trade forces and explain part of it)."""
    for sc in scenarios(sampler, 6, seed=10):
        contacts, forces = true_contacts(checker.kin, sc)
        one = contacts.take([0])
        w_pull = -contact_wrench(checker.kin, one.links, one.points, forces[:1])
        for solver in ("auto", "proxsuite"):
            checker.solver = solver
            r = checker.solve_contacts(sc.q0, w_pull, one)
            assert r.error > 0.9 * np.linalg.norm(w_pull)
            assert r.base_f_error > 0.9 * np.linalg.norm(forces[0])
            assert in_cone(r.forces, -one.normals, tol=1e-6).all()
    checker.solver = "auto"


# --- (d) ambiguity ---------------------------------------------------------------------


def test_points_on_one_line_of_action_on_one_link_explain_the_same_wrench(sampler,
                                                                          checker) -> None:
    """Singular case: on one link, every point of the force's line of action gives the
    same J^T F and r x F, so the QP cannot tell them apart (both score ~0). The second
    point is 5 cm back along the line, fixed to the same link (e.g. on a tool held by
    it), with the same normal so the force is in its cone too."""
    tested = 0
    for sc in scenarios(sampler, 4, seed=11):
        contacts, forces = true_contacts(checker.kin, sc)
        one, f = contacts.take([0]), forces[0]
        if not in_cone(f, -one.normals[0])[0]:
            continue  # the sliver outside the pyramid: not exact by design
        w = contact_wrench(checker.kin, one.links, one.points, f[None])
        back = SurfaceContacts(one.points - 0.05 * f / np.linalg.norm(f), one.links,
                               one.normals, np.zeros(1))
        both = SurfaceContacts(np.vstack([one.points, back.points]),
                               np.repeat(one.links, 2), np.repeat(one.normals, 2, axis=0),
                               np.zeros(2))
        scores = checker.score_single(sc.q0, w, both)
        assert scores.error.max() < 1e-9
        np.testing.assert_allclose(scores.forces, np.stack([f, f]), atol=1e-8)
        # ...and as a two-contact candidate set, any split of the force fits.
        assert checker.solve_contacts(sc.q0, w, both).error < 1e-6
        tested += 1
    assert tested >= 3


# --- (e) (f) solvers -----------------------------------------------------------------


def test_warm_start_needs_fewer_iterations_on_a_nearby_problem(sampler) -> None:
    """ProxSuite, warm-started from the previous solution, on a nearby problem (q moved
    1 mrad, W_hat and the points a little): fewer iterations than from cold, the same
    answer. Candidates are random points of the true links, so facets are active (a
    true contact's unconstrained optimum is feasible: 1-2 iterations from cold). An
    unrelated problem is solved from cold, exactly as by a fresh checker."""
    surface, rng = robot_surface(), np.random.default_rng(12)
    warm_iters, cold_iters = [], []
    for sc in scenarios(sampler, 10, seed=13):
        warm, cold = QPChecker(solver="proxsuite"), QPChecker(solver="proxsuite")
        contacts, forces = true_contacts(warm.kin, sc)
        w = contact_wrench(warm.kin, contacts.links, contacts.points, forces)
        pos, rot = warm.kin.link_poses()
        _, p_link, n_link = surface.sample(len(contacts), rng, link_ids=contacts.links)
        cands = SurfaceContacts(to_base(contacts.links, p_link, pos, rot), contacts.links,
                                to_base(contacts.links, n_link, pos, rot, points=False),
                                contacts.distance)
        warm.solve_contacts(sc.q0, w + rng.normal(size=13) * SIGMA_DOB, cands)
        q2, w2 = sc.q0 + rng.normal(0.0, 1e-3, 7), w + rng.normal(size=13) * SIGMA_DOB
        near = SurfaceContacts(cands.points + rng.normal(0.0, 1e-3, cands.points.shape),
                               cands.links, cands.normals, cands.distance)
        second, from_cold = warm.solve_contacts(q2, w2, near), cold.solve_contacts(q2, w2, near)
        assert second.status == from_cold.status == "solved"
        np.testing.assert_allclose(second.forces, from_cold.forces, atol=1e-5)
        warm_iters.append(second.iterations)
        cold_iters.append(from_cold.iterations)
        # Unrelated (another configuration): from cold, like a fresh checker.
        other = scenarios(sampler, 1, seed=100 + len(warm_iters))[0]
        o_contacts, o_forces = true_contacts(warm.kin, other)
        w3 = contact_wrench(warm.kin, o_contacts.links, o_contacts.points, o_forces)
        assert (warm.solve_contacts(other.q0, -w3, o_contacts).iterations
                == QPChecker(solver="proxsuite").solve_contacts(other.q0, -w3,
                                                                o_contacts).iterations)
    warm_iters, cold_iters = np.array(warm_iters), np.array(cold_iters)
    assert np.mean(warm_iters < cold_iters) >= 0.8
    assert warm_iters.mean() < 0.7 * cold_iters.mean()


def test_direct_solvers_equal_proxsuite(sampler) -> None:
    """The batch closed-form single-contact path and NNLS equal ProxSuite to 1e-6 N,
    on true and random candidates (all active sets), with and without weights."""
    surface, rng = robot_surface(), np.random.default_rng(14)
    for weights in (None, noise_weights(SIGMA_DOB)):
        auto = QPChecker(weights=weights)
        prox = QPChecker(weights=weights, solver="proxsuite")
        for sc in scenarios(sampler, 4, seed=15):
            contacts, forces = true_contacts(auto.kin, sc)
            w = (contact_wrench(auto.kin, contacts.links, contacts.points, forces)
                 + rng.normal(size=13) * SIGMA_DOB)
            pos, rot = auto.kin.link_poses()
            links, p_link, n_link = surface.sample(64, rng)
            cands = SurfaceContacts(to_base(links, p_link, pos, rot), links,
                                    to_base(links, n_link, pos, rot, points=False),
                                    np.zeros(64))
            batch = auto.score_single(sc.q0, w, cands)
            for i in range(64):
                one = cands.take([i])
                ref = prox.solve_contacts(sc.q0, w, one)
                nn = auto.solve_contacts(sc.q0, w, one)
                assert ref.status == "solved" and nn.solver == "nnls"
                for f in (batch.forces[i], nn.forces[0]):
                    np.testing.assert_allclose(f, ref.forces[0], atol=1e-6)
                assert abs(batch.error[i] - ref.error) < 1e-6
                assert abs(batch.objective[i] - ref.objective) < 1e-6 * max(1, ref.objective)
            for i in range(0, 64, 2):  # pairs, n_c = 2
                two = cands.take([i, i + 1])
                ref, nn = prox.solve_contacts(sc.q0, w, two), auto.solve_contacts(sc.q0, w, two)
                if two.links[0] != two.links[1]:  # same link: forces may be non-unique
                    np.testing.assert_allclose(nn.forces, ref.forces, atol=1e-6)
                assert abs(nn.error - ref.error) < 1e-6


def test_solve_projects_checks_and_reports_metrics(sampler, checker) -> None:
    sc = scenarios(sampler, 1, seed=16)[0]
    contacts, forces = true_contacts(checker.kin, sc)
    w = contact_wrench(checker.kin, contacts.links, contacts.points, forces)
    # 0.3 mm outside the surface: true contacts keep 1 mm from every other link, so
    # their own link stays the nearest.
    off = contacts.points + 3e-4 * contacts.normals
    r = checker.check(sc.q0, w, off)
    np.testing.assert_array_equal(r.contacts.links, contacts.links)
    assert np.all(r.contacts.distance <= 3e-4 + 1e-12)
    np.testing.assert_allclose(r.contacts.points, contacts.points, atol=3e-4)
    assert np.all(np.sum(r.contacts.normals * contacts.normals, axis=1) > 0.9)
    parts = np.array([r.jts_error, r.base_f_error, r.base_t_error])
    assert abs(np.linalg.norm(parts) - r.error) < 1e-12
    np.testing.assert_allclose(np.linalg.norm(w - r.wrench_opt), r.error)
    empty = checker.solve(sc.q0, w, np.zeros((0, 3)), [], np.zeros((0, 3)))
    assert empty.error == pytest.approx(np.linalg.norm(w)) and empty.forces.shape == (0, 3)
    with pytest.raises(ValueError):
        QPChecker(solver="qpswift")
