"""Where the second contact of a dual estimate may start, and the searches that pick it.

The samples CDM draws often miss the second contact's basin, and pairing them blindly
(the i-th sample of one k-means cluster with the i-th of the other, `kmeans_pairs`)
leaves it unvisited. `SecondContactSearch` widens the starts to a fixed area-uniform set
of surface search points (`pool`) and ranks pairs by how well they explain the wrench,
by least squares: against a remembered first contact (`complete`, with that contact's
force prior) or, without history, over spread-out samples as the first contact
(`search_pairs`). The refinement then polishes the best pairs (`refinement.Refinement`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdm_ros.clustering import kmeans
from cdm_ros.constants import FRICTION_MU, PAIR_SEARCH
from cdm_ros.inference.engine import ContactEstimate
from cdm_ros.inference.surface_refiner import ForcePrior, SurfaceRefiner, past
from cdm_ros.qp.friction_cone import DEFAULT_EDGES, pyramid
from cdm_ros.qp.projection import SurfaceContacts
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import to_base

SEARCH_POINTS = 512
"""Surface search points for the anchored second contact: a fixed area-uniform set
(SEARCH_SEED) where contact 2 may also start, besides the projected samples. On
validation seed 900 Table III is worse without them, most the varying-force world's
C-RMSE-2; figures: docs/eval/settings.md#search-points."""
PAIR_SEARCH_POINTS = 256
"""Default `pair_search_points`: of the SEARCH_POINTS search points, how many the pair
search tries as contact 2 (docs/eval/settings.md#pair-search)."""
PAIR_SEARCH_CHUNK = 8
"""Contact-1 starts the pair search costs between two looks at the deadline (8 starts x
~320 partners: ~2-3 ms on the development machine)."""
PUSHING_POOL = 1024
"""With `pushing_first`, the pairs of lowest least-squares cost among which the pushing
ones rank first (`search_pairs`): wider, pushing pairs that fit the wrench badly would
take the slots of pulling pairs that fit it well (validation seed 902:
docs/eval/settings.md#pair-search)."""
SEARCH_SEED = 0
"""Seed of the fixed set of surface search points (`Refinement(search_points=...)`)."""
ANCHOR_EXCLUSION_M = 0.05
"""Points of contact 1's link nearer than this to it are not candidates for the second
contact (they are contact 1 again)."""


def apart(links_a: np.ndarray, points_a: np.ndarray, links_b: np.ndarray,
          points_b: np.ndarray) -> np.ndarray:
    """Whether contacts a and b (broadcast: links (...), points (..., 3) m, base_link) can
    be two contacts: on different links, or ANCHOR_EXCLUSION_M or more apart on one.
    Two links meet at a joint, where contacts on both can be a few cm apart."""
    far = np.linalg.norm(points_a - points_b, axis=-1) >= ANCHOR_EXCLUSION_M
    return far | (links_a != links_b)


@dataclass
class Pool:
    """Starting points of one contact: pick (N,) the CDM sample (-2: a search point),
    links (N,), points (N, 3) and outward normals (N, 3), base_link."""

    pick: np.ndarray
    links: np.ndarray
    points: np.ndarray
    normals: np.ndarray


class SecondContactSearch:
    """The starts of a second contact and the least-squares searches over them.

    refiner: its `solve_forces` / `grid_costs` and its surface (for the search points);
    m: pairs `complete` returns; search_points: size of the fixed set (0: the samples only);
    pair_search, pair_search_points, pushing_first: see `search_pairs`; mu, edges: the
    friction pyramid it checks the pairs' forces against (the QP checker's).
    """

    def __init__(self, refiner: SurfaceRefiner, m: int, search_points: int = SEARCH_POINTS,
                 pair_search: int = PAIR_SEARCH,
                 pair_search_points: int = PAIR_SEARCH_POINTS,
                 pushing_first: bool = True, mu: float = FRICTION_MU,
                 edges: int = DEFAULT_EDGES) -> None:
        self.refiner = refiner
        self.m = m
        self.search_points = search_points
        self.pair_search = pair_search
        self.pair_search_points = pair_search_points
        self.pushing_first = pushing_first
        self.mu, self.edges = mu, edges  # the friction pyramid (the checker's)
        self._search: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def pool(self, kin: Kinematics, contacts: SurfaceContacts) -> Pool:
        """Where contact 2 may start: the projected samples (rows 0..n_p-1) and, with
        `search_points`, the fixed area-uniform set of touchable surface points (pick
        -2), base_link at kin's q."""
        picks = np.arange(len(contacts.points))
        if not self.search_points:
            return Pool(picks, contacts.links, contacts.points, contacts.normals)
        if self._search is None:
            rng = np.random.default_rng(SEARCH_SEED)
            self._search = self.refiner.surface.sample(self.search_points, rng)
        links, points_link, normals_link = self._search
        pos, rot = kin.link_poses()
        return Pool(np.concatenate([picks, np.full(len(links), -2)]),
                    np.concatenate([contacts.links, links]),
                    np.concatenate([contacts.points, to_base(links, points_link, pos, rot)]),
                    np.concatenate([contacts.normals,
                                    to_base(links, normals_link, pos, rot, points=False)]))

    def complete(self, kin: Kinematics, w_hat: np.ndarray, link_a: int,
                 point_a: np.ndarray, pool: Pool,
                 prior_mean: np.ndarray, prior_inv_var: np.ndarray) -> np.ndarray:
        """Indices (<= m,) into the pool of the points that best explain w_hat together
        with the anchor (least-squares residual of the pair, plus the anchor's force
        prior when it has one: prior_mean (2, 3) N, prior_inv_var (2,)), among those
        `apart` from it (nearer ones on its link are the anchor's own contact again)."""
        far = np.flatnonzero(apart(link_a, point_a, pool.links, pool.points))
        if len(far) == 0:
            far = np.arange(len(pool.points))
        links = np.stack([np.full(len(far), link_a), pool.links[far]], axis=1)
        points = np.stack([np.broadcast_to(point_a, (len(far), 3)), pool.points[far]], 1)
        prior = None
        if prior_inv_var.any():
            prior = ForcePrior(np.broadcast_to(prior_mean, (len(far), 2, 3)),
                               np.broadcast_to(prior_inv_var, (len(far), 2)))
        _, forces, resid = self.refiner.solve_forces(kin, w_hat, links, points, prior)
        cost = (resid**2).sum(1) + (0.0 if prior is None else prior.cost(forces))
        return far[np.argsort(cost)[: self.m]]

    def search_pairs(self, kin: Kinematics, w_hat: np.ndarray, contacts: SurfaceContacts,
                     n_pairs: int, deadline_s: float | None = None
                     ) -> tuple[Pool, np.ndarray]:
        """Without history: contact 1 at the samples nearest pair_search k-means centres
        of the projected samples, contact 2 at every sample and the first
        pair_search_points search points `apart` from it; returns the
        pool and the rows (n_pairs, 2) into it of the pairs of lowest least-squares cost
        (`SurfaceRefiner.grid_costs`), best first. With `pushing_first`, among the
        PUSHING_POOL pairs of lowest cost those whose least-squares forces both lie in
        their friction pyramids (they push into the surface) rank before the others,
        each group by its cost: a pair that explains the wrench only by pulling
        (a contact slid along its line of action to the far side of the link, most
        often) is one the friction-cone ranking of the refined candidates would reject,
        and it would take a slot from a physical pair (docs/eval/settings.md#pair-search).

        Anytime: the contact-1 starts are costed PAIR_SEARCH_CHUNK at a time, those of
        the most populated clusters first; past `deadline_s` (a `time.perf_counter()`
        instant) no further chunk starts, and the best pairs of the starts costed so far
        are returned (at least one chunk always runs). Without a deadline every start is
        costed, whatever the chunking."""
        starts = kmeans(contacts.points, min(self.pair_search, len(contacts.points)), seed=0)
        nearest = np.argmin(np.linalg.norm(
            contacts.points[None] - starts.centers[:, None], axis=2), axis=1)
        sizes = np.bincount(starts.labels, minlength=len(starts.centers))
        ordered = nearest[np.argsort(-sizes, kind="stable")]
        _, at = np.unique(ordered, return_index=True)
        first = ordered[np.sort(at)]  # distinct samples, most populated cluster first
        pool = self.pool(kin, contacts)  # rows 0..n_p-1: the samples themselves
        n = len(contacts.points) + min(self.pair_search_points,
                                       len(pool.points) - len(contacts.points))
        points = pool.points[:n]
        if self.pushing_first:
            facets = pyramid(-pool.normals[:n], self.mu, self.edges)[1]  # (n, m, 3)
        ias, ibs, costs, pushes = [], [], [], []
        for lo in range(0, len(first), PAIR_SEARCH_CHUNK):
            if costs and past(deadline_s):
                break
            chunk = first[lo:lo + PAIR_SEARCH_CHUNK]
            fit = self.refiner.grid_costs(kin, w_hat, pool.links[:n], points, chunk)
            keep = apart(pool.links[chunk][:, None], points[chunk][:, None],
                         pool.links[None, :n], points[None])  # (chunk, n)
            rows, cols = np.nonzero(keep)  # row-major: each start's partners in order
            ias.append(chunk[rows])
            ibs.append(cols)
            costs.append(fit.cost[rows, cols])
            if self.pushing_first:
                pushing = ((fit.f1 @ facets[chunk].transpose(0, 2, 1) >= 0).all(2)
                           & ((facets[None] @ fit.f2[..., None])[..., 0] >= 0).all(2))
                pushes.append(pushing[rows, cols])
        ia, ib, cost = np.concatenate(ias), np.concatenate(ibs), np.concatenate(costs)
        best = np.argsort(cost, kind="stable")[:PUSHING_POOL if self.pushing_first else n_pairs]
        if self.pushing_first:  # among the best by least squares, pushing pairs first
            pulls = ~np.concatenate(pushes)[best]
            best = best[np.argsort(pulls, kind="stable")[:n_pairs]]
        return pool, np.stack([ia[best], ib[best]], axis=1)


def kmeans_pairs(est: ContactEstimate, m: int) -> np.ndarray:
    """(n, 2) sample indices, n <= m: the i-th sample of one k-means cluster with the i-th
    of the other, each cluster ordered by distance to its centre (the engine's labels
    when it clustered into two; else, or when they leave a cluster empty, k-means')."""
    labels = est.labels
    if labels is None or est.centers_base.shape[0] != 2 \
            or not all((labels == c).any() for c in (0, 1)):
        labels = kmeans(est.samples_base, 2, seed=0).labels
    groups = []
    for c in (0, 1):
        idx = np.flatnonzero(labels == c)
        centre = est.samples_base[idx].mean(0)
        order = np.argsort(np.linalg.norm(est.samples_base[idx] - centre, axis=1))
        groups.append(idx[order])
    n = min(m, len(groups[0]), len(groups[1]))
    return np.stack([groups[0][:n], groups[1][:n]], axis=1)
