"""k-means (cdm_ros/clustering.py): the shared pairwise distances change nothing."""

from __future__ import annotations

import numpy as np

from cdm_ros.clustering import _sq_dist, kmeans, kmeans_plus_plus


def test_kmeans_plus_plus_picks_the_same_centres_with_the_pairwise_matrix():
    rng = np.random.default_rng(3)
    for n, k in ((64, 32), (10, 10), (5, 2)):
        points = rng.normal(size=(n, 3))
        points[: n // 3] = points[0]  # ties: duplicated points
        a = kmeans_plus_plus(points, k, np.random.default_rng(n))
        b = kmeans_plus_plus(points, k, np.random.default_rng(n), _sq_dist(points, points))
        assert np.array_equal(a, b)


def test_kmeans_orders_clusters_largest_first_and_is_seeded():
    rng = np.random.default_rng(4)
    points = np.concatenate([rng.normal(0, 0.01, (40, 3)), rng.normal(1, 0.01, (24, 3))])
    a, b = kmeans(points, 2, seed=7), kmeans(points, 2, seed=7)
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.centers, b.centers)
    assert (a.labels == 0).sum() == 40 and np.allclose(a.centers[0], 0, atol=0.01)
