"""The contact particle filter baseline (`cdm_ros.eval.particle_filter`).

Trajectories come from the scenario sampler, the MuJoCo simulator and the DOB, fed
to the filter exactly as CDM-his sees them in Exp. #3 (16 windows ending at steps
59, 75, ..., 299). The simulations and filter runs are shared per module: a handful
of trajectories each, so the whole file stays well under 40 s.
"""

from __future__ import annotations

import numpy as np
import pytest

from cdm_ros.constants import SECOND_CONTACT_STEP
from cdm_ros.estimation.dob import DisturbanceObserver
from cdm_ros.eval.particle_filter import (
    WINDOW_ENDS,
    ContactParticleFilter,
    PFEstimate,
    systematic_resample,
)
from cdm_ros.eval.pf_harness import localization_errors, simulate_windows
from cdm_ros.qp.checker import QPChecker
from cdm_ros.qp.pair import pair_qp
from cdm_ros.qp.projection import SurfaceContacts
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import robot_surface, to_base
from cdm_ros.sim.scenario import ScenarioSampler
from cdm_ros.sim.simulator import Simulator, contact_truth

N_SINGLE = 5
N_DUAL = 5
LOCALIZATION_TOL_M = 0.02
"""A single contact counts as localized within 2 cm. The filter's own precision is
~1 mm (walk floor 1.5 mm, local mean; measured median 0.1 cm over 30 trajectories),
while its failure mode is a wrong mode of the QP error (a near-singular location on
another part of the arm, typically 10-30 cm away): 2 cm separates the two, with room
for the DOB's lag of a moving arm."""


@pytest.fixture(scope="module")
def checker() -> QPChecker:
    return QPChecker()


@pytest.fixture(scope="module")
def trajectories() -> dict[int, list]:
    """(recording, qs (16, 7), w_hats (16, 13)) per n_c in {1, 2}, fixed seed."""
    sampler, sim, dob = ScenarioSampler(), Simulator(), DisturbanceObserver()
    rng = np.random.default_rng(2025)
    return {1: [simulate_windows(sampler, sim, dob, rng, 1) for _ in range(N_SINGLE)],
            2: [simulate_windows(sampler, sim, dob, rng, 2) for _ in range(N_DUAL)]}


@pytest.fixture(scope="module")
def runs(checker: QPChecker, trajectories: dict[int, list]) -> dict[int, list]:
    """The filter's estimates (16 per trajectory) for every trajectory."""
    pf = ContactParticleFilter(checker, seed=0)
    return {n_c: [pf.run_sequence(qs, ws) for _, qs, ws in trajs]
            for n_c, trajs in trajectories.items()}


def _last_errors(trajectories: list, runs: list) -> list[tuple[float, np.ndarray]]:
    kin = Kinematics()
    return [localization_errors(ests[-1].points_base,
                                contact_truth(rec, int(WINDOW_ENDS[-1]), kin)[1])
            for (rec, _, _), ests in zip(trajectories, runs)]


# --- building blocks ---------------------------------------------------------------


def test_windows_are_the_cdm_his_sequence() -> None:
    assert WINDOW_ENDS.tolist() == list(range(59, 300, 16))


def test_systematic_resampling_keeps_each_particle_its_share() -> None:
    rng = np.random.default_rng(0)
    w = rng.random(50)
    w /= w.sum()
    for n in (50, 200):
        counts = np.bincount(systematic_resample(w, rng, n), minlength=50)
        # Systematic resampling: each index n w_i rounded down or up, never further.
        assert counts.sum() == n
        assert np.all(np.abs(counts - n * w) < 1.0 + 1e-9)


def test_localization_errors_assign_one_estimate_per_contact() -> None:
    truth = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    est = np.array([[0.9, 0.0, 0.0], [0.0, 0.2, 0.0]])
    m, c = localization_errors(est, truth)
    assert m == pytest.approx(0.15) and c == pytest.approx([0.2, 0.1])
    m1, c1 = localization_errors(est[:1], truth)  # fewer estimates: nearest one
    assert m1 == pytest.approx((0.9 + 0.1) / 2) and c1 == pytest.approx([0.9, 0.1])


def test_pair_qp_equals_the_checkers_exact_two_contact_qp(checker: QPChecker,
                                                          trajectories: dict) -> None:
    """Batched n_c = 2 QP against the checker's solve, on the true first contact
    paired with random surface points and the true second contact."""
    surface = robot_surface()
    rng = np.random.default_rng(1)
    pf = ContactParticleFilter(checker, n_particles=10, seed=0)
    for rec, qs, ws in trajectories[2][:3]:
        links, points, normals, forces = contact_truth(rec, int(WINDOW_ENDS[-1]), checker.kin)
        checker.kin.update(qs[-1])
        pos, rot = checker.kin.link_poses()
        cl, cp, cn = surface.sample(40, rng)
        cand = SurfaceContacts(np.vstack([to_base(cl, cp, pos, rot), points[1:]]),
                               np.concatenate([cl, links[1:]]),
                               np.vstack([to_base(cl, cn, pos, rot, points=False),
                                          normals[1:]]), np.zeros(41))
        fixed = SurfaceContacts(points[:1], links[:1], normals[:1], np.zeros(1))
        obj, f_cand, f_fixed = pair_qp(checker.kin, ws[-1], fixed, cand, pf.weights,
                                       checker.mu, checker.edges, forces[0])
        exact = np.array([checker.solve(qs[-1], ws[-1], np.vstack([points[0], cand.points[i]]),
                                        [links[0], cand.links[i]],
                                        np.vstack([normals[0], cand.normals[i]]),
                                        pf.weights).objective for i in range(41)])
        np.testing.assert_allclose(obj, exact, rtol=1e-7, atol=1e-9)
        # The true pair's optimal forces are the checker's too. (Not necessarily the
        # applied ones: a pair is often nearly singular, an internal force along the
        # line between the points changing W* little.)
        ref = checker.solve(qs[-1], ws[-1], points, links, normals, pf.weights).forces
        np.testing.assert_allclose(f_fixed[-1], ref[0], atol=1e-4)
        np.testing.assert_allclose(f_cand[-1], ref[1], atol=1e-4)


# --- the filter ----------------------------------------------------------------------


def test_single_contact_is_localized_within_2_cm(trajectories: dict, runs: dict) -> None:
    errors = np.array([m for m, _ in _last_errors(trajectories[1], runs[1])])
    print(f"single-contact last-window errors (cm): {np.round(100 * errors, 2)}, "
          f"median {100 * np.median(errors):.2f}")
    # At least 4 of 5: the QP error's basin about a contact can be a few mm wide
    # (the friction cone follows the local face normal, which at a rim or chamfer
    # changes within mm: the error goes from 3 to ~200 within 3 mm), and a particle
    # filter may then settle in the nearest broad mode instead. One of these five is
    # such a case (a rim of link 4 at its joint with link 3; the filter finds it from
    # other seeds).
    assert np.sum(errors < LOCALIZATION_TOL_M) >= len(errors) - 1
    assert np.median(errors) < 0.005  # measured 0.1 cm: a mode found, not just near it
    # The hard case ends with two contacts (the first set stuck 5 cm off on link 3,
    # restarted once, then a second set for the residual): the others with one.
    assert sum(ests[-1].n_c == 1 for ests in runs[1]) >= len(runs[1]) - 1
    for ests in runs[1]:
        assert len(ests) == len(WINDOW_ENDS)
        assert all(isinstance(e, PFEstimate) for e in ests)


def test_dual_contact_starts_a_second_set_after_the_second_contact(
        trajectories: dict, runs: dict) -> None:
    starts = []
    for ests in runs[2]:
        started = [int(step) for step, e in zip(WINDOW_ENDS, ests) if e.started_second]
        starts.append(started)
        assert ests[-1].n_c == 2
    print(f"second-set starts (window end steps): {starts}")
    late = [bool(s) and s[0] > SECOND_CONTACT_STEP for s in starts]
    assert sum(late) >= len(starts) - 1  # most: a first set stuck early may start one
    errors = _last_errors(trajectories[2], runs[2])
    m = np.array([e[0] for e in errors])
    print(f"dual-contact last-window M errors (cm): {np.round(100 * m, 2)}")
    assert np.median(m) < LOCALIZATION_TOL_M


def test_single_contact_trajectories_rarely_start_a_second_set(runs: dict) -> None:
    # Only a first set stuck in a wrong mode for 3+ updates starts one (and the
    # second set, finding the contact, then replaces it): at most one in five.
    assert sum(any(e.started_second for e in ests) for ests in runs[1]) <= 1


def test_particles_stay_on_the_touchable_surface(checker: QPChecker,
                                                 trajectories: dict) -> None:
    surface = robot_surface()
    _, qs, ws = trajectories[2][0]
    pf = ContactParticleFilter(checker, n_particles=200, seed=3)
    for q, w in zip(qs, ws):
        pf.update(q, w)
    assert pf.n_sets == 2
    for k in range(pf.n_sets):
        s = pf.sets[k]
        assert len(s.links) == 200
        for link in np.unique(s.links):
            pts = s.points[s.links == link]
            d = surface.signed_distance_link(int(link), pts)[0]
            assert np.abs(d).max() < 1e-9
            face = surface._distance[int(link)].closest_face(pts)
            # Points on a cap's rim edge may report the cap's face: allow a few.
            assert surface.touchable[int(link)][face].mean() > 0.98
        # The same, in base_link at the last q (what the filter scores).
        links, pts_base, normals = pf.particles_base(qs[-1], k)
        pos, rot = checker.kin.link_poses()
        dist = surface.signed_distance_base(pts_base, pos, rot)[0]
        assert np.abs(dist[np.arange(len(links)), links]).max() < 1e-9
        assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)


def test_same_seed_same_estimates_other_seed_other_particles(checker: QPChecker,
                                                             trajectories: dict) -> None:
    _, qs, ws = trajectories[1][0]
    a = ContactParticleFilter(checker, n_particles=100, seed=7).run_sequence(qs[:4], ws[:4])
    pf = ContactParticleFilter(checker, n_particles=100, seed=7)
    b = pf.run_sequence(qs[:4], ws[:4])
    for x, y in zip(a, b):
        assert np.array_equal(x.points_base, y.points_base)
        assert np.array_equal(x.links, y.links) and x.error == y.error
    # reset restarts the random stream too: the same filter repeats itself
    c = pf.run_sequence(qs[:4], ws[:4])
    assert np.array_equal(c[-1].points_base, a[-1].points_base)
    d = ContactParticleFilter(checker, n_particles=100, seed=8).run_sequence(qs[:4], ws[:4])
    assert not np.array_equal(d[0].points_base, a[0].points_base)
