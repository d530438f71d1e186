"""CDM samples polished by physics: which samples to refine, and the refined output.

Single contact (predicted n_c = 1): the samples are projected onto the nearest link,
scored one by one with the friction-cone QP (noise-weighted), and the best `m` are slid
along their links by `SurfaceRefiner`. Dual contact: k-means splits the samples into two
clusters; the i-th sample of one cluster (ordered by distance to its centre) is paired
with the i-th of the other, and `m` pairs are refined jointly. Each candidate ends in its
own local minimum, so distinct modes stay distinct. The output keeps the refined points
as the samples (m or 2m of them), their residuals and force estimates, and the
friction-cone QP of the best candidate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from cdm_ros.clustering import kmeans
from cdm_ros.inference.engine import CDMEngine, ContactEstimate
from cdm_ros.inference.refine import SurfaceRefiner
from cdm_ros.observation import Observation
from cdm_ros.qp.checker import QPChecker, QPResult, noise_weights
from cdm_ros.qp.projection import SurfaceContacts
from cdm_ros.sim.sensors import DEFAULT_NOISE

DEFAULT_REFINED = 8
"""Candidates refined per inference (single) or pairs (dual)."""
DUAL_PRIOR_M = 0.01
"""Pairs are refined with a 1 cm prior around CDM's points (see SurfaceRefiner.refine)."""


@dataclass
class RefinedEstimate:
    """A ContactEstimate after refinement (base_link, m and N)."""

    samples_base: np.ndarray
    """(m * n_c, 3) refined points, candidate-major (pairs stay adjacent for n_c = 2)."""
    n_contacts: int
    centers_base: np.ndarray
    """(n_c, 3) the best candidate's points (lowest residual)."""
    residuals: np.ndarray
    """(m,) noise-weighted residual norm of each candidate."""
    forces_base: np.ndarray
    """(m, n_c, 3) N least-squares forces of each candidate."""
    best: QPResult
    """Friction-cone QP of the best candidate (forces inside the cone)."""
    latency_ms: float
    """Refinement time alone."""
    source_indices: np.ndarray
    """(m, n_c) index of the CDM sample each refined point started from."""

    def merged_cloud(self, samples_base: np.ndarray) -> np.ndarray:
        """The n_p samples with the refined points in place of their starting samples."""
        cloud = np.array(samples_base, dtype=float, copy=True)
        cloud[self.source_indices.ravel()] = self.samples_base
        return cloud


class Refinement:
    """Selects candidates from a ContactEstimate and refines them."""

    def __init__(self, checker: QPChecker | None = None, refiner: SurfaceRefiner | None = None,
                 m: int = DEFAULT_REFINED) -> None:
        self.checker = checker or QPChecker()
        self.refiner = refiner or SurfaceRefiner()
        self.weights = noise_weights(DEFAULT_NOISE.sigma_wrench())
        self.m = m

    def _project(self, est: ContactEstimate, q: np.ndarray) -> SurfaceContacts:
        """Samples onto their links. With the engine's SDF distances the link is known
        and a local projection suffices; otherwise the exact nearest-link search."""
        if est.link_distance is None:
            return self.checker.project(q, est.samples_base)
        kin = self.checker.kin
        kin.update(q)
        pos, rot = kin.link_poses()
        links = np.argmin(np.abs(est.link_distance), axis=1)
        points, normals = self.refiner.project(links, est.samples_base, pos, rot)
        return SurfaceContacts(points, links, normals,
                               np.linalg.norm(points - est.samples_base, axis=1))

    def __call__(self, est: ContactEstimate, q: np.ndarray, w_hat: np.ndarray
                 ) -> RefinedEstimate:
        t0 = time.perf_counter()
        contacts = self._project(est, q)
        if est.n_contacts == 1:
            scores = self.checker.score_single(q, w_hat, contacts, self.weights)
            pick = np.argsort(scores.objective)[: self.m, None]  # (m, 1)
            links, points = contacts.links[pick], contacts.points[pick]
        else:
            labels = est.labels
            if labels is None or est.centers_base.shape[0] != 2:
                labels = kmeans(est.samples_base, 2, seed=0).labels
            groups = []
            for c in (0, 1):
                idx = np.flatnonzero(labels == c)
                centre = est.samples_base[idx].mean(0)
                order = np.argsort(np.linalg.norm(est.samples_base[idx] - centre, axis=1))
                groups.append(idx[order])
            n = min(self.m, len(groups[0]), len(groups[1]))
            pick = np.stack([groups[0][:n], groups[1][:n]], axis=1)  # (n, 2)
            links, points = contacts.links[pick], contacts.points[pick]
        kin = self.checker.kin
        kin.update(q)
        prior = None if est.n_contacts == 1 else DUAL_PRIOR_M
        out = self.refiner.refine(kin, np.asarray(w_hat, float), links, points, prior,
                                  normals_base=contacts.normals[pick])
        objective = out.residual**2
        if prior is not None:  # rank pairs by data and prior together, as refined
            objective = objective + (out.travel_m**2).sum(1) / prior**2
        best = int(np.argmin(objective))
        qp = self.checker.solve(q, w_hat, out.points_base[best], out.link_ids[best],
                                out.normals_base[best], self.weights)
        return RefinedEstimate(out.points_base.reshape(-1, 3), est.n_contacts,
                               out.points_base[best], out.residual, out.forces_base, qp,
                               (time.perf_counter() - t0) * 1e3, pick)


class RefiningEngine:
    """A CDMEngine whose published output is refined (cdm_node's `refine` parameter).

    Algorithm 2's history stays the engine's own (unrefined) samples, as in the paper;
    the returned estimate carries the n_p-sample cloud with the refined points in place
    of the samples they started from, and the best refined candidate as the centres.
    """

    def __init__(self, engine: CDMEngine, refinement: Refinement | None = None) -> None:
        self.engine = engine
        self.refinement = refinement or Refinement()

    def reset_history(self) -> None:
        self.engine.reset_history()

    def step(self, obs: Observation) -> ContactEstimate:
        est = self.engine.step(obs)
        refined = self.refinement(est, obs.q.astype(float), obs.wrench[-1].astype(float))
        return replace(est, samples_base=refined.merged_cloud(est.samples_base),
                       centers_base=refined.centers_base,
                       latency_ms=est.latency_ms + refined.latency_ms)
