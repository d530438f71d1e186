"""Deterministic k-means for small point sets (CDM's 64 samples), plain numpy.

Lloyd iterations from k-means++ seeding (Arthur & Vassilvitskii 2007), all draws from
one `numpy.random.Generator` seeded by the caller, so a seed gives the same clusters on
every run. Shared by the runtime (clusters of the samples into n_c contacts) and the
QP scoring / paper metrics (C-RMSE uses the k-means centres).

Conventions: ties go to the lowest index (np.argmin); a cluster left empty restarts at
the point farthest from its centre; clusters are returned largest first (ties: the
one holding the lowest point index first), so their order depends on the data, not on
the seeding's draw order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(slots=True)
class KMeansResult:
    """centers (k, D), labels (N,) in 0..k-1, inertia: sum of squared distances of the
    points to their centres (units of the points squared), iterations: Lloyd steps of
    the kept run."""

    centers: np.ndarray
    labels: np.ndarray
    inertia: float
    iterations: int


def _sq_dist(points: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """(N, k) squared distances; differences, not the expanded form, for exact ties."""
    diff = points[:, None, :] - centers[None, :, :]
    return np.sum(diff * diff, axis=2)


def kmeans_plus_plus(points: np.ndarray, k: int, rng: np.random.Generator,
                     pairwise: np.ndarray | None = None) -> np.ndarray:
    """Indices (k,) of k-means++ initial centres among points (N, D). pairwise: their
    `_sq_dist(points, points)` (N, N), when the caller has it (the same numbers as
    computing each column on its way: element by element the same operations)."""
    n = len(points)

    def column(i: int) -> np.ndarray:
        return _sq_dist(points, points[i:i + 1])[:, 0] if pairwise is None else pairwise[:, i]

    chosen = [int(rng.integers(n))]
    d2 = column(chosen[0])
    for _ in range(1, k):
        total = d2.sum()
        if total > 0.0:  # next centre drawn with probability proportional to D^2
            idx = int(np.searchsorted(np.cumsum(d2), rng.random() * total, side="right"))
            idx = min(idx, n - 1)
        else:  # every point sits on a centre already
            idx = int(rng.integers(n))
        chosen.append(idx)
        d2 = np.minimum(d2, column(idx))
    return np.array(chosen)


def _lloyd(points: np.ndarray, centers: np.ndarray, max_iter: int
           ) -> tuple[np.ndarray, np.ndarray, float, int]:
    k = len(centers)
    labels = np.full(len(points), -1)
    for it in range(1, max_iter + 1):
        d2 = _sq_dist(points, centers)
        new = np.argmin(d2, axis=1)
        if np.array_equal(new, labels):
            return centers, labels, float(d2[np.arange(len(points)), labels].sum()), it - 1
        labels = new
        onehot = (labels[:, None] == np.arange(k)).astype(float)  # (N, k)
        counts = onehot.sum(axis=0)
        centers = (onehot.T @ points) / np.maximum(counts, 1.0)[:, None]
        served = d2[np.arange(len(points)), labels]
        for empty in np.flatnonzero(counts == 0):  # restart at the worst-served point
            far = int(np.argmax(served))
            centers[empty], labels[far], served[far] = points[far], empty, -1.0
    d2 = _sq_dist(points, centers)
    return centers, labels, float(d2[np.arange(len(points)), labels].sum()), max_iter


def kmeans(points: np.ndarray, k: int, seed: int | np.random.Generator = 0,
           n_init: int = 3, max_iter: int = 100) -> KMeansResult:
    """k clusters of points (N, D): the best (lowest inertia) of n_init seeded runs.

    seed: an int, or a Generator to draw from (advanced by the call).
    """
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or len(points) == 0:
        raise ValueError(f"points must be (N, D) with N >= 1, got {points.shape}")
    if not 1 <= k <= len(points):
        raise ValueError(f"k must be in 1..{len(points)}, got {k}")
    if k == 1:  # what Lloyd converges to from any start, without the restarts
        center = points.mean(axis=0, keepdims=True)
        inertia = float(np.square(points - center).sum())
        return KMeansResult(center, np.zeros(len(points), dtype=int), inertia, 1)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    best: tuple[np.ndarray, np.ndarray, float, int] | None = None
    pairwise = _sq_dist(points, points) if k > 2 else None  # shared by the n_init starts
    for _ in range(max(1, n_init)):
        init = points[kmeans_plus_plus(points, k, rng, pairwise)]
        run = _lloyd(points, init.copy(), max_iter)
        if best is None or run[2] < best[2]:
            best = run
    centers, labels, inertia, iters = best
    # Canonical order: largest cluster first, ties by the lowest member index.
    sizes = np.bincount(labels, minlength=k)
    first = np.array([np.flatnonzero(labels == c).min() if sizes[c] else len(points)
                      for c in range(k)])
    order = np.lexsort((first, -sizes))
    rank = np.empty(k, dtype=int)
    rank[order] = np.arange(k)
    return KMeansResult(centers[order], rank[labels], inertia, iters)
