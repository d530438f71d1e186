"""Scoring one CDM output (n_p samples and a predicted n_c) with the QP of eq. (2).

Two readings of the samples, both reported:
(a) clusters: k-means of the raw samples into n_c clusters (`cdm_ros.clustering`),
    the centres projected onto the surface, and one QP for those n_c contacts;
(b) best of samples: the best contacts that are themselves samples. For n_c = 1 every
    (projected) sample is a single-contact candidate, solved in one batch, and the
    lowest QP error wins. For n_c = 2 the pair is one sample from each cluster. All
    |C1| x |C2| pairs (up to 32 x 32 = 1024 QPs) would cost more than cdm_node's 16 ms
    period (docs/eval/settings.md#pair-search-bound), so the search is bounded: each
    sample is first scored paired with the other cluster's projected centre (n_p QPs),
    and the best `top_m` of each cluster by that score are then paired exhaustively
    (top_m^2 QPs). Ranking a sample by its single-contact QP error alone
    would be cheaper but uninformative: one point cannot explain two contacts' wrench,
    so its lone score says little about how well it explains its own contact.

The paper's sample metrics, given the true contacts r (n_true, 3):
- M-RMSE = (1/n_true) sum_j min_i ||r_j - x_i|| over all raw samples x_i (Exp. #1);
- C-RMSE-j = ||r_j - c_j|| (Exp. #3), c the k-means centres of the raw samples with
  k = n_true (the paper's "number of clusters equal to the number of contacts"; the
  predicted n_c's clusters are reused when it is equal). Centres are matched to the
  truth by the assignment with the lowest total distance (all permutations: k <= 2
  in the paper); C-RMSE-j is reported in the truth's order (j = 1: the first contact).
Distances in m, base_link.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from cdm_ros.clustering import KMeansResult, kmeans
from cdm_ros.qp.checker import QPChecker, QPResult, SingleScores
from cdm_ros.qp.projection import SurfaceContacts

DEFAULT_TOP_M = 8
"""Samples per cluster kept for the exhaustive pair search (n_c = 2)."""


@dataclass(slots=True)
class ClusterScore:
    """(a): centers (n_c, 3) raw k-means centres, labels (n_p,) cluster per sample,
    result: the QP of the projected centres (result.contacts: points, links, normals,
    projection distances)."""

    centers: np.ndarray
    labels: np.ndarray
    result: QPResult


@dataclass(slots=True)
class BestOfSamples:
    """(b): indices (n_c,) of the chosen samples (cluster order), result: their QP,
    qps: how many QPs the search solved (n_c = 1: the n_p of the batch, plus the
    winner's re-solve for its QPResult)."""

    indices: np.ndarray
    result: QPResult
    qps: int


@dataclass(slots=True)
class SampleMetrics:
    """m_rmse (m); c_rmse (n_true,) m in the truth's order; matched_centers (n_true, 3):
    the k-means centre assigned to each true contact."""

    m_rmse: float
    c_rmse: np.ndarray
    matched_centers: np.ndarray


@dataclass(slots=True)
class SampleScore:
    """Everything about one CDM output. samples: the projected samples (with their
    projection distances); single: each sample alone as a single contact; cluster (a);
    best (b); metrics when the truth was given."""

    n_c: int
    samples: SurfaceContacts
    single: SingleScores
    cluster: ClusterScore
    best: BestOfSamples
    metrics: SampleMetrics | None


def m_rmse(samples: np.ndarray, truth: np.ndarray) -> float:
    """(1/n_true) sum_j min_i ||r_j - x_i||: samples (N, 3), truth (n_true, 3), m."""
    samples, truth = np.asarray(samples, float), np.asarray(truth, float).reshape(-1, 3)
    dist = np.linalg.norm(truth[:, None, :] - samples[None, :, :], axis=2)
    return float(dist.min(axis=1).mean())


def c_rmse(centers: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """C-RMSE-j (n_true,) m and the matched centre index per truth (n_true,).

    centers (k, 3), truth (n_true, 3), k >= n_true: the assignment (one centre per true
    contact) with the lowest total distance; exhaustive, for the paper's k <= 2.
    """
    centers, truth = np.asarray(centers, float), np.asarray(truth, float).reshape(-1, 3)
    dist = np.linalg.norm(truth[:, None, :] - centers[None, :, :], axis=2)  # (n_true, k)
    rows = np.arange(len(truth))
    best = min(itertools.permutations(range(len(centers)), len(truth)),
               key=lambda perm: dist[rows, list(perm)].sum())
    match = np.array(best, dtype=int)
    return dist[rows, match], match


def sample_metrics(samples: np.ndarray, truth: np.ndarray, seed: int = 0,
                   clusters: KMeansResult | None = None) -> SampleMetrics:
    """M-RMSE and C-RMSE of raw samples (N, 3) against the truth (n_true, 3), m.

    clusters: k-means of the samples to reuse when it has n_true clusters.
    """
    truth = np.asarray(truth, dtype=float).reshape(-1, 3)
    if clusters is None or len(clusters.centers) != len(truth):
        clusters = kmeans(samples, len(truth), seed=seed)
    values, match = c_rmse(clusters.centers, truth)
    return SampleMetrics(m_rmse(samples, truth), values, clusters.centers[match])


def _best_pair(checker: QPChecker, q: np.ndarray, w_hat: np.ndarray,
               samples: SurfaceContacts, labels: np.ndarray, centres: SurfaceContacts,
               top_m: int, weights: np.ndarray | None) -> BestOfSamples:
    members = [np.flatnonzero(labels == c) for c in (0, 1)]
    qps = 0
    keep = []
    for c, other in ((0, 1), (1, 0)):  # rank each cluster's samples against the other
        errors = []
        for i in members[c]:
            pair = [i, -1] if c == 0 else [-1, i]
            contacts = _pair(samples, centres, pair, other)
            errors.append(checker.solve_contacts(q, w_hat, contacts, weights).error)
        qps += len(members[c])
        keep.append(members[c][np.argsort(errors, kind="stable")[:top_m]])
    best: tuple[float, np.ndarray, QPResult] | None = None
    for i, j in itertools.product(keep[0], keep[1]):
        result = checker.solve_contacts(q, w_hat, samples.take([i, j]), weights)
        qps += 1
        if best is None or result.error < best[0]:
            best = (result.error, np.array([i, j]), result)
    assert best is not None
    return BestOfSamples(best[1], best[2], qps)


def _pair(samples: SurfaceContacts, centres: SurfaceContacts, pair: list[int],
          other: int) -> SurfaceContacts:
    """Sample pair[c] with, in the slot marked -1, the projected centre `other`."""
    parts = [samples.take([k]) if k >= 0 else centres.take([other]) for k in pair]
    return SurfaceContacts(np.vstack([p.points for p in parts]),
                           np.concatenate([p.links for p in parts]),
                           np.vstack([p.normals for p in parts]),
                           np.concatenate([p.distance for p in parts]))


def score_samples(checker: QPChecker, q: np.ndarray, w_hat: np.ndarray,
                  samples_base: np.ndarray, n_c: int, truth: np.ndarray | None = None,
                  seed: int = 0, top_m: int = DEFAULT_TOP_M,
                  weights: np.ndarray | None = None) -> SampleScore:
    """Score CDM samples (n_p, 3) m, base_link, for a predicted n_c in {1, 2}, at q (7,)
    rad against W_hat (13,). truth: true contact points (n_true, 3) for the metrics.
    seed: k-means seeding."""
    if n_c not in (1, 2):
        raise ValueError(f"n_c must be 1 or 2, got {n_c}")
    samples_base = np.asarray(samples_base, dtype=float).reshape(-1, 3)
    if len(samples_base) < n_c:
        raise ValueError(f"{len(samples_base)} samples cannot give {n_c} contacts")
    clusters = kmeans(samples_base, n_c, seed=seed)
    # One projection call for samples and centres: its cost is mostly per link queried.
    both = checker.project(q, np.vstack([samples_base, clusters.centers]))
    n_p = len(samples_base)
    projected, centres = both.take(np.arange(n_p)), both.take(np.arange(n_p, n_p + n_c))
    single = checker.score_single(q, w_hat, projected, weights)
    cluster = ClusterScore(clusters.centers, clusters.labels,
                           checker.solve_contacts(q, w_hat, centres, weights))
    if n_c == 1:
        i = int(np.argmin(single.error))
        best = BestOfSamples(np.array([i]), checker.solve_contacts(
            q, w_hat, projected.take([i]), weights), n_p + 1)
    else:
        best = _best_pair(checker, q, w_hat, projected, clusters.labels, centres, top_m,
                          weights)
    metrics = None
    if truth is not None:
        metrics = sample_metrics(samples_base, truth, seed, clusters)
    return SampleScore(n_c, projected, single, cluster, best, metrics)
