"""Scoring CDM outputs: the k-means, the paper's sample metrics, and both readings
(clusters, best of samples) of a synthetic output around true contacts."""

from __future__ import annotations

import numpy as np
import pytest

from cdm_ros.clustering import kmeans, kmeans_plus_plus
from cdm_ros.qp.checker import QPChecker
from cdm_ros.qp.friction_cone import in_cone
from cdm_ros.qp.scoring import c_rmse, m_rmse, sample_metrics, score_samples
from cdm_ros.robot.contact_wrench import contact_wrench
from cdm_ros.robot.surface import to_base
from cdm_ros.sim.scenario import ScenarioSampler


def blobs(rng: np.random.Generator, centres: np.ndarray, sizes: list[int], spread: float
          ) -> tuple[np.ndarray, np.ndarray]:
    points = np.vstack([c + rng.normal(0.0, spread, (n, 3)) for c, n in zip(centres, sizes)])
    labels = np.repeat(np.arange(len(sizes)), sizes)
    order = rng.permutation(len(points))
    return points[order], labels[order]


# --- (g) k-means -----------------------------------------------------------------------


def test_kmeans_recovers_separated_blobs_largest_first() -> None:
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0.0, 0.5], [0.3, 0.1, 0.6], [-0.2, 0.2, 0.3]])
    points, truth = blobs(rng, centres, [30, 22, 12], 0.005)
    for k in (2, 3):
        result = kmeans(points, k, seed=1)
        assert result.centers.shape == (k, 3) and result.labels.shape == (64,)
        sizes = np.bincount(result.labels)
        assert np.all(np.diff(sizes) <= 0)  # largest cluster first
    result = kmeans(points, 3, seed=1)
    # Same partition as the blobs, cluster c = blob c (blobs are sized 30 > 22 > 12).
    np.testing.assert_array_equal(result.labels, truth)
    np.testing.assert_allclose(result.centers, centres, atol=0.004)
    expected = sum(np.sum((points[truth == c] - points[truth == c].mean(0)) ** 2)
                   for c in range(3))
    assert result.inertia == pytest.approx(expected)


def test_kmeans_is_deterministic_for_a_seed() -> None:
    rng = np.random.default_rng(2)
    points = rng.normal(size=(64, 3))  # no structure: the seed decides
    a, b = kmeans(points, 2, seed=7), kmeans(points, 2, seed=7)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.centers, b.centers)
    gen = kmeans(points, 2, seed=np.random.default_rng(7))
    np.testing.assert_array_equal(gen.labels, a.labels)
    np.testing.assert_array_equal(kmeans_plus_plus(points, 2, np.random.default_rng(3)),
                                  kmeans_plus_plus(points, 2, np.random.default_rng(3)))


def test_kmeans_edge_cases() -> None:
    points = np.array([[0.0, 0.0, 0.0]] * 5 + [[1.0, 0.0, 0.0]] * 3)
    one = kmeans(points, 1)
    np.testing.assert_allclose(one.centers[0], points.mean(axis=0))
    dup = kmeans(points, 3)  # only two distinct points: no NaN, every point labelled
    assert np.isfinite(dup.centers).all() and dup.inertia == pytest.approx(0.0)
    two = kmeans(points, 2)
    np.testing.assert_allclose(two.centers, [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    for bad in (0, 9):
        with pytest.raises(ValueError):
            kmeans(points, bad)


# --- (h) metrics -------------------------------------------------------------------------


def test_m_rmse_is_the_mean_over_contacts_of_the_nearest_sample_distance() -> None:
    samples = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [5.0, 5.0, 5.0]])
    truth = np.array([[0.1, 0.0, 0.0], [1.0, 0.2, 0.0]])
    assert m_rmse(samples, truth) == pytest.approx((0.1 + 0.2) / 2)
    assert m_rmse(samples, truth[:1]) == pytest.approx(0.1)
    assert m_rmse(samples, samples[:2]) == 0.0


def test_c_rmse_matches_centres_to_the_truth_by_the_best_assignment() -> None:
    truth = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # first, second contact
    centres = np.array([[1.0, 0.03, 0.0], [0.0, 0.0, 0.04]])  # k-means order differs
    values, match = c_rmse(centres, truth)
    np.testing.assert_allclose(values, [0.04, 0.03])  # C-RMSE-1, C-RMSE-2
    np.testing.assert_array_equal(match, [1, 0])
    # The assignment minimises the total, not each distance greedily.
    values, match = c_rmse(np.array([[0.6, 0.0, 0.0], [2.0, 0.0, 0.0]]), truth)
    np.testing.assert_array_equal(match, [0, 1])
    np.testing.assert_allclose(values, [0.6, 1.0])


def test_sample_metrics_of_two_blobs_around_the_truth() -> None:
    rng = np.random.default_rng(4)
    truth = np.array([[0.2, 0.0, 0.4], [0.0, 0.3, 0.6]])
    shifted = truth + np.array([0.01, 0.0, 0.0])
    samples, _ = blobs(rng, shifted, [32, 32], 0.002)
    metrics = sample_metrics(samples, truth, seed=0)
    np.testing.assert_allclose(metrics.c_rmse, 0.01, atol=0.002)
    assert metrics.m_rmse < 0.01
    np.testing.assert_allclose(metrics.matched_centers, shifted, atol=0.002)


# --- scoring a CDM output ------------------------------------------------------------------


@pytest.fixture(scope="module")
def cases() -> list:
    sampler, rng = ScenarioSampler(), np.random.default_rng(5)
    return [sampler.sample(rng) for _ in range(6)]


def test_score_samples_near_the_truth(cases) -> None:
    checker, rng = QPChecker(), np.random.default_rng(6)
    kin = checker.kin
    seen, bounded = set(), 0
    for sc in cases:
        kin.update(sc.q0)
        pos, rot = kin.link_poses()
        links = np.array([c.link for c in sc.contacts])
        truth = to_base(links, np.array([c.point_link for c in sc.contacts]), pos, rot)
        forces = np.array([c.force_base for c in sc.contacts])
        w = contact_wrench(kin, links, truth, forces) + rng.normal(0.0, 0.02, 13)
        n_c = len(links)
        seen.add(n_c)
        # A CDM-like output: 64 samples within a few mm of the true contacts.
        samples = np.repeat(truth, 64 // n_c, axis=0) + rng.normal(0.0, 0.003, (64, 3))
        score = score_samples(checker, sc.q0, w, samples, n_c, truth=truth, seed=0)
        assert score.samples.points.shape == (64, 3) and score.single.error.shape == (64,)
        assert score.cluster.centers.shape == (n_c, 3)
        assert sorted(score.cluster.result.contacts.links) == sorted(links)
        # The bound needs the true forces feasible where the scored points are: inside
        # the inscribed friction pyramid at the truth (the cone's sliver outside it is
        # not), and at the projected centres (a centre 2 mm off can cross one of the
        # shells' sharp edges, where the normal, and so the cone, turns).
        normals = to_base(links, np.array([c.normal_link for c in sc.contacts]), pos, rot,
                          points=False)
        fitted = score.cluster.result.contacts
        order = [list(fitted.links).index(link) for link in links]
        if in_cone(forces, -normals).all() and in_cone(forces, -fitted.normals[order]).all():
            bounded += 1
            assert score.cluster.result.error < 1.0
            assert score.best.result.error < 1.0
        assert len(set(score.cluster.labels[score.best.indices])) == n_c  # one per cluster
        if n_c == 1:  # the best single sample is the argmin of the batch scores
            assert score.best.result.error == pytest.approx(score.single.error.min(),
                                                            abs=1e-9)
        assert score.metrics is not None
        assert score.metrics.m_rmse < 0.003 and np.all(score.metrics.c_rmse < 0.003)
        if n_c == 1:  # far worse against the opposite wrench: a contact only pushes
            # (two contacts facing each other can swap roles and explain -W too)
            assert score_samples(checker, sc.q0, -w, samples, 1).best.result.error > 3.0
    assert seen == {1, 2}
    assert bounded >= 4
    with pytest.raises(ValueError):
        score_samples(checker, cases[0].q0, w, samples, 3)
