"""The paper's PF baseline: a contact particle filter on the link surfaces.

After Manuelli & Tedrake (2016), "Localizing external contact using proprioceptive
sensors: the contact particle filter", with the multi-contact rule of the paper's
ref. [10161173] (related work: "an additional particle set is initialized when the
sensor measurements cannot be explained using a current set of particles"). It is
fed what CDM-his sees in Exp. #3: one update per 16 ms window of a 300 ms trajectory
(windows ending at steps 59, 75, ..., 299: WINDOW_ENDS), each with the DOB estimate
W_hat (13,) and q (7,) at the window's last sample; its output is a single solution
per contact (`PFEstimate`).

State: one or two particle sets. A particle is a point on one link's touchable
surface, stored in that link's frame (link id, point, outward normal), so it rides
with the link when q changes; it is expressed in base_link only to be scored.

One iteration of a set (ITERATIONS per update, a fixed number, so the cost per window
is bounded):
1. motion: a random walk constrained to the surface: a Gaussian step in the tangent
   plane (sigma shrinking with the set's age, `walk_sigma`; LONG_STEP_FRACTION of the
   steps at the initial sigma), re-projected onto the same link
   (`RobotSurface.closest_near_link`); a step that lands on a covered joint cap, or whose
   projection is farther than MAX_PROJECTION_M, is undone. JUMP_FRACTION of the
   particles then try a jump onto a neighbouring link near a joint, and FRESH_FRACTION
   are replaced by uniform surface samples, so the set can still find a mode it has
   missed. A new set's first proposal is INITIAL_DRAW_FACTOR x n uniform samples.
2. weights: exp(-e^2 / (2 s^2)), e^2 = ||W_hat - W*||^2_W the noise-weighted QP error
   (W = diag(1/sigma_dob^2), sigma_dob = `observer_noise_sigma()`: the simulator's
   sensor noise `DEFAULT_NOISE.sigma_wrench()` through the DOB's first-order filter)
   and s = LIKELIHOOD_SCALE (annealed from ANNEAL_SCALE0 over a new set's first
   iterations). A particle of a lone set is a single-contact QP (exact, vectorised:
   `QPChecker.score_single`). A second-set particle is scored as the pair (it, first
   set's current estimate): the n_c = 2 QP, solved for all particles at once, exactly,
   by `pair_qp`; the first set's particles likewise as pairs with the second set's
   estimate (after SECOND_SET_WARMUP, with the ANCHOR_SIGMA_M prior).
3. estimate: the weighted mean of the particles on the best particle's link within
   ESTIMATE_RADIUS_M of it, projected back onto that link (a local posterior mean: it
   averages the walk's jitter out without mixing modes).
4. systematic resampling (back to n_particles).

Multi-contact (the paper's "user-defined threshold"): the best single-contact
explanation (lowest single-contact weighted QP error over the particles) is compared
with SECOND_SET_THRESHOLD; above it for TRIGGER_UPDATES consecutive updates, a second
set is started uniformly over the other links (at most one contact per link, as in
the dataset). A set that explained the previous window but not the current one is
held (not iterated) until the rule decides, so that it keeps the first contact's
location; a set that has never explained the data since the reset is instead
restarted once (it is stuck in a wrong mode: no sign of a second contact). With two
sets, below REMOVE_THRESHOLD for TRIGGER_UPDATES consecutive
updates, single contact explains the data again and the set whose particles explain
it alone is kept.

Frames: base_link unless named *_link. Units: m, N, N m, rad; QP errors e in units of
sigma_dob (dimensionless) unless called the paper's QP error.
`python -m cdm_ros.eval.particle_filter` prints the Exp. #3-style evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree

from cdm_ros.constants import (
    LOOP_PERIOD_S,
    SIM_DT,
    TRAJECTORY_STEPS,
    WINDOW_STEPS,
)
from cdm_ros.dataset.validate import observer_noise_sigma
from cdm_ros.qp.checker import QPChecker, noise_weights
from cdm_ros.qp.pair import pair_qp
from cdm_ros.qp.projection import SurfaceContacts
from cdm_ros.robot.surface import RobotSurface, to_base
from cdm_ros.robot.vec import tangent_basis

# --- documented parameters ----------------------------------------------------------

DEFAULT_N_PARTICLES = 500
"""Particles per set after its first weighting. The touchable surface is ~0.29 m^2: 500
particles are ~2.4 cm apart if spread uniformly (~1.2 cm for the first proposal, see
INITIAL_DRAW_FACTOR), about one initial walk step."""
INITIAL_DRAW_FACTOR = 4
"""A new set's first proposal: this many times n_particles uniform surface samples
(~1.2 cm apart for 500 particles), weighted once and resampled to n_particles. Scoring
is cheap next to the walk's projections, and a set started with the finer draw falls
into a wrong local minimum of the QP error less often."""
ITERATIONS = 3
"""Iterations (motion, weights, resampling) per update: bounds the cost per window."""
LIKELIHOOD_SCALE = 1.0
"""s of exp(-e^2 / (2 s^2)), e the noise-weighted QP error (dimensionless, in units of
the DOB's filtered noise sigma). At s = 1 this is the Gaussian likelihood of eq. (1)
with white DOB noise: the true contacts leave e ~ 3 (a chi with 13 - 3 n_c degrees of
freedom), points a few mm to 1 cm off leave e ~ 10 to several hundred (the friction
cone follows the local face normal). Larger s were worse on dual contacts and no better
on single ones (docs/eval/settings.md#likelihood-scale)."""
ANNEAL_SCALE0 = 8.0
"""A new set's likelihood scale; it decays by ANNEAL_DECAY per iteration down to s
(reached after ~8 iterations). Why: at s = 1 the first weighting already keeps little
but the best initial mode; tempered, the next-best modes survive until the walk has
refined them, and fewer sets end in a wrong mode (docs/eval/settings.md#annealing)."""
ANNEAL_DECAY = 0.75
WALK_SIGMA0_M = 0.015
"""Tangent-plane random-walk sigma (per axis) of a new set: ~ the initial spacing."""
WALK_DECAY = 0.8
"""Per iteration factor on the walk sigma: sigma_k = max(min, sigma0 decay^k)."""
WALK_SIGMA_MIN_M = 0.0015
"""Floor of the walk sigma, ~ the localization accuracy the QP error resolves (it
rises from ~3 to ~10 sigma_dob within the first cm) without freezing the set."""
LONG_STEP_FRACTION = 0.1
"""Walk steps taken with WALK_SIGMA0_M instead of the age's sigma."""
FRESH_FRACTION = 0.05
"""Particles per iteration replaced by uniform surface samples (robustness)."""
JUMP_FRACTION = 0.05
"""Particles per iteration that try a jump onto a neighbouring link (`_jump`)."""
JUMP_RADIUS_M = 0.015
"""A jump lands on the neighbour's nearest touchable pool point if it is this near."""
POOL_SPACING_M = 0.002
"""Mean spacing of the per-link touchable sample pools the jumps land on (~72k points
in all; built once per surface)."""
ESTIMATE_RADIUS_M = 0.02
"""Radius about the best particle of the local weighted mean that is the estimate."""
SECOND_SET_THRESHOLD = 12.0
"""Start a second set when the best single-contact QP error (noise-weighted, units of
sigma_dob) stays above this for TRIGGER_UPDATES updates: between what one contact
leaves (the true single contact ~3, rarely 10 when the DOB lags a moving arm; a
converged filter a few) and what two contacts explained by one point leave once the
second force has built up (16 and more); figures:
docs/eval/settings.md#second-set-threshold."""
REMOVE_THRESHOLD = 8.0
"""Drop the second set when the best single-contact error stays below this (hysteresis
below SECOND_SET_THRESHOLD, so that a borderline case does not toggle every update)."""
TRIGGER_UPDATES = 2
"""Consecutive updates a threshold must be crossed for: one window can be a transient
(the DOB's 10 ms time constant against a step in force), two are not."""
CONVERGED_AGE = 9
"""Iterations (3 updates) the first set runs before its error may count towards the
second-set rule: a set still converging from its uniform start leaves large errors
that say nothing about a second contact (the walk sigma is then ~2 mm)."""
SECOND_SET_WARMUP = 6
"""Iterations (2 updates) a new second set runs against the held first set before the
first set is refined again, as pairs with the second set's estimate."""
ANCHOR_SIGMA_M = 0.003
"""While a second set exists, the first set's weights carry a Gaussian prior of this
sigma about where its single-contact phase had put it (its estimate when the second
set started). Why: that phase saw the first contact alone for 90 ms or more, while
a pair of contacts is often nearly ambiguous (other pairs explain W_hat almost as
well); without the prior the resampling forgets that history and the first contact
drifts along the ambiguity (docs/eval/settings.md#anchor-sigma)."""
PROJECTION_K = 8
"""Nearest face centroids `closest_near_link` tests per point."""
MAX_PROJECTION_M = 0.01
"""A walk step whose projection is farther than this from the stepped point crossed a
sharp edge or a gap (the surface bent away): undone."""

WINDOW_STRIDE = round(LOOP_PERIOD_S / SIM_DT)
"""Steps between window ends: one update per CDM inference period (16 ms)."""
WINDOW_ENDS = np.arange(WINDOW_STEPS - 1, TRAJECTORY_STEPS, WINDOW_STRIDE)
"""Last sample of each window CDM-his sees in Exp. #3: 59, 75, ..., 299 (16 windows)."""


# --- results ------------------------------------------------------------------------


@dataclass(slots=True)
class PFEstimate:
    """The filter's single solution after one update. Frames: base_link.

    points_base: (n_c, 3) m; links: (n_c,) link ids; normals_base: (n_c, 3) outward unit;
    forces: (n_c, 3) N, the QP's optimal forces for these points; n_c: 1 or 2.
    error: ||W_hat - W*|| of the estimate, the paper's QP error (mixed units);
    weighted_error: the same residual, noise-weighted (units of sigma_dob).
    single_error: the best single-contact weighted error over the particles (what the
    second-set rule compares with its thresholds).
    started_second / removed_second: the second set was started / dropped this update.
    """

    points_base: np.ndarray
    links: np.ndarray
    normals_base: np.ndarray
    forces: np.ndarray
    n_c: int
    error: float
    weighted_error: float
    single_error: float
    started_second: bool
    removed_second: bool


@dataclass(slots=True)
class _Set:
    """One particle set, link frames: links (N,), points (N, 3) m, normals (N, 3)
    outward unit; age: iterations run (drives the walk sigma and the annealing);
    exclude: a link its fresh samples and jumps avoid (-1: none); est_link, est_point,
    est_normal: its estimate after the last weighting (link frame); force: the
    estimate's force (3,) N base_link, the warm start of pair QPs against it;
    anchor: (link, point in its frame), the estimate when a second set started."""

    links: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    age: int = 0
    exclude: int = -1
    est_link: int = -1
    est_point: np.ndarray | None = None
    est_normal: np.ndarray | None = None
    force: np.ndarray | None = None
    anchor: tuple[int, np.ndarray] | None = None


@lru_cache(maxsize=2)
def _touchable_pool(surface: RobotSurface) -> list[tuple[cKDTree, np.ndarray, np.ndarray]]:
    """Per link: a KD-tree over area-uniform touchable samples (~POOL_SPACING_M apart),
    the samples (n, 3) and their outward normals (n, 3), link frame. A fixed seed: the
    pool is part of the filter's definition, not of its random stream."""
    rng = np.random.default_rng(0)
    pool = []
    for link in range(surface.n_links):
        n = int(np.ceil(surface.areas[link] / POOL_SPACING_M**2))
        _, points, normals = surface.sample(n, rng, np.full(n, link))
        pool.append((cKDTree(points), points, normals))
    return pool


def walk_sigma(age: int) -> float:
    """Random-walk sigma (m, per tangent axis) of a set that has run `age` iterations."""
    return max(WALK_SIGMA_MIN_M, WALK_SIGMA0_M * WALK_DECAY**age)


def systematic_resample(weights: np.ndarray, rng: np.random.Generator,
                        n: int | None = None) -> np.ndarray:
    """Indices (n,) (n = len(weights) by default) drawn by systematic resampling from
    normalised weights (N,): one uniform offset, n evenly spaced pointers (the
    lowest-variance standard scheme)."""
    n = len(weights) if n is None else int(n)
    cdf = np.cumsum(weights)
    cdf[-1] = 1.0  # rounding must not leave the last pointer past the end
    return np.searchsorted(cdf, (rng.random() + np.arange(n)) / n, side="right")


# --- the filter ---------------------------------------------------------------------


class ContactParticleFilter:
    """Contact particle filter (module doc). Not thread-safe.

    checker: the QPChecker to use (a new one by default): its pyramid (mu, edges),
    surface and Kinematics, which the filter updates to each q. n_particles: per set.
    seed: the random stream, restarted by `reset`, so a filter's outputs are a function
    of the seed and the inputs. iterations, likelihood_scale: ITERATIONS, LIKELIHOOD_SCALE.
    sigma: per-channel noise (13,) that whitens the residual (observer_noise_sigma()).
    """

    def __init__(self, checker: QPChecker | None = None,
                 n_particles: int = DEFAULT_N_PARTICLES, seed: int = 0,
                 iterations: int = ITERATIONS, likelihood_scale: float = LIKELIHOOD_SCALE,
                 sigma: np.ndarray | None = None) -> None:
        self.checker = checker if checker is not None else QPChecker()
        self.surface: RobotSurface = self.checker.surface
        self.n_particles, self.seed = int(n_particles), int(seed)
        self.iterations, self.scale = int(iterations), float(likelihood_scale)
        self.weights = noise_weights(observer_noise_sigma() if sigma is None else sigma)
        self._pool = _touchable_pool(self.surface)
        self.reset()

    # ----------------------------------------------------------------- public API

    def reset(self) -> None:
        """Forget everything: one uniform first set, no second set, the seed's stream."""
        self.rng = np.random.default_rng(self.seed)
        self.sets: list[_Set] = [self._uniform_set(-1)]
        self._above = self._below = 0  # consecutive updates beyond a threshold
        self._holding = False  # the single set is held (`_update_one`)
        self._last_single = np.inf  # the last update's best single-contact error
        self._explained = False  # some update's error was below SECOND_SET_THRESHOLD
        self._restarted = False  # the first set was restarted (`_update_one`)

    @property
    def n_sets(self) -> int:
        return len(self.sets)

    def update(self, q: np.ndarray, w_hat: np.ndarray) -> PFEstimate:
        """One window: q (7,) rad and the DOB estimate W_hat (13,) at its last sample."""
        q, w_hat = np.asarray(q, dtype=float), np.asarray(w_hat, dtype=float)
        kin = self.checker.kin
        kin.update(q)
        pos, rot = kin.link_poses()
        self._poses = (pos, rot)
        n_sets = len(self.sets)
        if n_sets == 1:
            e_single = self._update_one(q, w_hat, pos, rot)
        else:
            e_single = self._update_two(q, w_hat, pos, rot)
        return self._estimate(q, w_hat, pos, rot, e_single, started=len(self.sets) > n_sets,
                              removed=len(self.sets) < n_sets)

    def _update_one(self, q: np.ndarray, w_hat: np.ndarray, pos: np.ndarray,
                    rot: np.ndarray) -> float:
        """One set: iterate it, or hold it; start a second set by the rule (module
        doc). Returns the best single-contact weighted error (sigma_dob units)."""
        s = self.sets[0]
        pre = float(np.sqrt(self._single_min(s, q, w_hat)))
        # A set that explained the last window but not this one has seen the data
        # change (a new contact), not its chance to improve: held until the rule
        # decides, it keeps the first contact's location instead of drifting to
        # explain two contacts with one (docs/eval/settings.md#holding-the-first-set).
        self._holding = pre > SECOND_SET_THRESHOLD and (
            self._holding or self._last_single <= SECOND_SET_THRESHOLD)
        e = pre
        if not self._holding:
            for _ in range(self.iterations):
                e = float(np.sqrt(self._iterate(s, None, q, w_hat, pos, rot, fresh=True)))
        # Only a set that had the time to converge (or explained the data before) can
        # fail to explain the data.
        above = e > SECOND_SET_THRESHOLD and (s.age >= CONVERGED_AGE or self._holding)
        self._above = self._above + 1 if above else 0
        if self._above >= TRIGGER_UPDATES:
            if not self._explained and not self._restarted:
                # Never explained the data since the reset: this set is stuck in a
                # wrong mode, which says nothing about a second contact. Start it
                # afresh (once); only if that fails too does a second set start.
                fresh = self._uniform_set(-1)
                # Until its first weighting, the old estimate stands.
                fresh.est_link, fresh.est_point = s.est_link, s.est_point
                fresh.est_normal, fresh.force = s.est_normal, s.force
                self.sets, self._restarted = [fresh], True
            else:
                s.anchor = (s.est_link, s.est_point.copy())
                self.sets.append(self._uniform_set(s.est_link))
            self._above, self._holding = 0, False
        self._explained |= e <= SECOND_SET_THRESHOLD
        self._last_single = e
        return e

    def _update_two(self, q: np.ndarray, w_hat: np.ndarray, pos: np.ndarray,
                    rot: np.ndarray) -> float:
        """Two sets: iterate them as pairs; drop one by the rule (module doc). Returns
        the best single-contact weighted error over both sets' particles."""
        best = np.inf
        for _ in range(self.iterations):
            best = np.inf
            for k in (1, 0):  # newest first: it is conditioned on the older's estimate
                if k == 0 and self.sets[1].age < SECOND_SET_WARMUP:
                    continue  # held: a young second set's estimate would mislead it
                # The first set's mode is established: it takes no fresh samples
                # (scored with a partner, they could only pull it away); the second
                # one's avoid the first one's link.
                best = min(best, self._iterate(self.sets[k], self.sets[1 - k], q, w_hat,
                                               pos, rot, fresh=k == 1))
        if self.sets[1].age <= SECOND_SET_WARMUP:  # the first set was held throughout
            best = min(best, self._single_min(self.sets[0], q, w_hat))
        e = float(np.sqrt(best))
        self._below = self._below + 1 if e < REMOVE_THRESHOLD else 0
        if self._below >= TRIGGER_UPDATES:
            self._drop_second(q, w_hat)
            self._below = 0
        self._last_single = e
        return e

    def run_sequence(self, qs: np.ndarray, w_hats: np.ndarray) -> list[PFEstimate]:
        """`reset`, then one `update` per window: qs (W, 7), w_hats (W, 13)."""
        self.reset()
        return [self.update(q, w) for q, w in zip(qs, w_hats)]

    def particles_base(self, q: np.ndarray, k: int = 0
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Set k's particles at q (7,): link ids (N,), points and normals (N, 3), base."""
        s = self.sets[k]
        self.checker.kin.update(np.asarray(q, dtype=float))
        pos, rot = self.checker.kin.link_poses()
        return (s.links.copy(), to_base(s.links, s.points, pos, rot),
                to_base(s.links, s.normals, pos, rot, points=False))

    # ----------------------------------------------------------------- one iteration

    def _iterate(self, s: _Set, other: _Set | None, q: np.ndarray, w_hat: np.ndarray,
                 pos: np.ndarray, rot: np.ndarray, fresh: bool) -> float:
        """Motion, weights, estimate, resampling of set s (conditioned on `other`'s
        estimate when given; fresh: replace FRESH_FRACTION by uniform samples).
        Returns the best single-contact objective (e^2) of its particles."""
        if s.age > 0:  # a new set's uniform draw is its first proposal
            self._walk(s, walk_sigma(s.age))
            if fresh:
                self._refresh(s)
        s.age += 1
        contacts = self._contacts(s, pos, rot)
        single = self.checker.score_single(q, w_hat, contacts, self.weights)
        if other is None or other.est_point is None:
            objective, forces = single.objective, single.forces
        else:
            objective, forces = self._pair_scores(other, contacts, w_hat, pos, rot)
        scale = max(self.scale, ANNEAL_SCALE0 * ANNEAL_DECAY ** (s.age - 1))
        logw = -objective / (2.0 * scale**2)
        if s.anchor is not None:  # the prior from this set's single-contact phase
            link, point = s.anchor
            anchor = to_base(np.array([link]), point[None], pos, rot)[0]
            d2 = np.sum(np.square(contacts.points - anchor), axis=1)
            logw = logw - d2 / (2.0 * ANCHOR_SIGMA_M**2)
        w = np.exp(logw - logw.max())
        w /= w.sum()
        self._set_estimate(s, w, forces, contacts)
        keep = systematic_resample(w, self.rng, self.n_particles)
        s.links, s.points, s.normals = s.links[keep], s.points[keep], s.normals[keep]
        return float(single.objective.min())

    def _contacts(self, s: _Set, pos: np.ndarray, rot: np.ndarray) -> SurfaceContacts:
        """Set s's particles as SurfaceContacts in base_link."""
        return SurfaceContacts(to_base(s.links, s.points, pos, rot), s.links,
                               to_base(s.links, s.normals, pos, rot, points=False),
                               np.zeros(len(s.links)))

    def _single_min(self, s: _Set, q: np.ndarray, w_hat: np.ndarray) -> float:
        """Lowest single-contact objective (e^2) over set s's particles at q."""
        pos, rot = self._poses
        return float(self.checker.score_single(q, w_hat, self._contacts(s, pos, rot),
                                               self.weights).objective.min())

    def _pair_scores(self, cond: _Set, contacts: SurfaceContacts, w_hat: np.ndarray,
                     pos: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Weighted objectives (N,) and the particles' forces (N, 3) of the pairs
        (particle, cond's estimate); updates nothing."""
        link = cond.est_link
        point = to_base(np.array([link]), cond.est_point[None], pos, rot)
        normal = to_base(np.array([link]), cond.est_normal[None], pos, rot, points=False)
        fixed = SurfaceContacts(point, np.array([link]), normal, np.zeros(1))
        objective, forces, _ = pair_qp(self.checker.kin, w_hat, fixed, contacts,
                                       self.weights, self.checker.mu, self.checker.edges,
                                       cond.force)
        return objective, forces

    def _set_estimate(self, s: _Set, w: np.ndarray, forces: np.ndarray,
                      contacts: SurfaceContacts) -> None:
        """The local weighted mean about the best particle, on its link (module doc)."""
        best = int(np.argmax(w))
        link = int(s.links[best])
        near = (s.links == link) & (np.linalg.norm(s.points - s.points[best], axis=1)
                                    <= ESTIMATE_RADIUS_M)
        mean = (w[near, None] * s.points[near]).sum(0) / w[near].sum()
        point, normal = self._project(link, mean[None], s.points[best][None],
                                      s.normals[best][None])
        s.est_link, s.est_point, s.est_normal = link, point[0], normal[0]
        s.force = forces[best].copy()

    # ----------------------------------------------------------------- surface moves

    def _walk(self, s: _Set, sigma: float) -> None:
        """Tangent-plane Gaussian step of every particle (sigma, or WALK_SIGMA0_M for
        LONG_STEP_FRACTION of them), back onto its own link; then JUMP_FRACTION of them
        try a jump onto a neighbouring link (`_jump`)."""
        t = tangent_basis(s.normals)  # (N, 2, 3)
        n = len(s.links)
        # A few long steps keep exploring the cm around a mode the set may have
        # settled in wrongly (a local minimum of the QP error), whatever its age.
        scale = np.where(self.rng.random(n) < LONG_STEP_FRACTION, WALK_SIGMA0_M, sigma)
        step = scale[:, None] * self.rng.standard_normal((n, 2))
        moved = s.points + np.einsum("nk,nkj->nj", step, t)
        for link in np.unique(s.links):
            sel = np.flatnonzero(s.links == link)
            s.points[sel], s.normals[sel] = self._project(int(link), moved[sel],
                                                          s.points[sel], s.normals[sel])
        self._jump(s)

    def _jump(self, s: _Set) -> None:
        """Move JUMP_FRACTION of the particles (random ones) onto the link before or
        after theirs (random), to the nearest point of that link's touchable sample
        pool (`_touchable_pool`), if it is within JUMP_RADIUS_M.

        Why: a walk never leaves its link, and a contact near a joint is explained
        almost as well from the neighbour's housing a cm away, where a set can settle
        (it did, before jumps and long steps: docs/eval/settings.md#jumps); the
        fresh uniform samples land near the truth too rarely to get it out.
        """
        n = len(s.links)
        k = round(JUMP_FRACTION * n)
        if k == 0:
            return
        idx = self.rng.choice(n, size=k, replace=False)
        target = s.links[idx] + self.rng.choice([-1, 1], size=k)
        target = np.where((target < 0) | (target >= self.surface.n_links),
                          2 * s.links[idx] - target, target)  # the only neighbour
        if s.exclude >= 0:
            idx, target = idx[target != s.exclude], target[target != s.exclude]
        pos, rot = self._poses
        base = to_base(s.links[idx], s.points[idx], pos, rot)
        for link in np.unique(target):
            sel = target == link
            local = (base[sel] - pos[link]) @ rot[link]  # R^T (x - p), row-wise
            tree, points, normals = self._pool[link]
            dist, near = tree.query(local, distance_upper_bound=JUMP_RADIUS_M)
            ok = np.isfinite(dist)
            rows = idx[sel][ok]
            s.links[rows], s.points[rows], s.normals[rows] = link, points[near[ok]], \
                normals[near[ok]]

    def _project(self, link: int, points_link: np.ndarray, old_points: np.ndarray,
                 old_normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (N, 3) near `link` onto it: surface points and outward normals (N, 3),
        link frame. `closest_near_link` answers with a point of the surface whether or not
        it can certify it as the closest one, which is all a random walk needs. Where
        the projection lands on a covered joint cap or is farther than
        MAX_PROJECTION_M, the move is undone (old points and normals (N, 3) kept)."""
        closest, normal = self.surface.closest_near_link(np.full(len(points_link), link),
                                                         points_link, PROJECTION_K)
        reject = (np.linalg.norm(closest - points_link, axis=1) > MAX_PROJECTION_M) | \
            self._on_cap(link, closest)
        closest[reject], normal[reject] = old_points[reject], old_normals[reject]
        return closest, normal

    def _on_cap(self, link: int, points_link: np.ndarray) -> np.ndarray:
        """(N,) bool: on shell faces a neighbour covers (`RobotSurface.is_touchable`)."""
        return ~self.surface.is_touchable(link, points_link)

    def _refresh(self, s: _Set) -> None:
        """Replace FRESH_FRACTION of the particles (random ones) by uniform samples."""
        n = len(s.links)
        k = round(FRESH_FRACTION * n)
        if k == 0:
            return
        idx = self.rng.choice(n, size=k, replace=False)
        links, points, normals = self._sample(k, s.exclude)
        s.links[idx], s.points[idx], s.normals[idx] = links, points, normals

    def _sample(self, n: int, exclude: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """n area-uniform surface points (link ids, points, normals; link frames),
        avoiding link `exclude` (-1: none)."""
        p = self.surface.areas.copy()
        if exclude >= 0:
            p[exclude] = 0.0
        links = self.rng.choice(self.surface.n_links, size=n, p=p / p.sum())
        return self.surface.sample(n, self.rng, links)

    def _uniform_set(self, exclude: int) -> _Set:
        """A new set: INITIAL_DRAW_FACTOR x n_particles uniform samples, which its
        first weighting resamples to n_particles."""
        links, points, normals = self._sample(INITIAL_DRAW_FACTOR * self.n_particles,
                                              exclude)
        return _Set(links, points, normals, exclude=exclude)

    # ----------------------------------------------------------------- multi-contact

    def _drop_second(self, q: np.ndarray, w_hat: np.ndarray) -> None:
        """Back to one set: the one whose best particle alone explains W_hat best."""
        keep = self.sets[int(np.argmin([self._single_min(s, q, w_hat) for s in self.sets]))]
        keep.exclude, keep.anchor, self.sets = -1, None, [keep]

    def _estimate(self, q: np.ndarray, w_hat: np.ndarray, pos: np.ndarray,
                  rot: np.ndarray, single: float, started: bool, removed: bool
                  ) -> PFEstimate:
        """The sets' estimates that exist (a just-started set has none yet), with the
        exact QP (the checker's n_c-contact solve) of them together."""
        sets = [s for s in self.sets if s.est_point is not None]
        links = np.array([s.est_link for s in sets], dtype=int)
        points = to_base(links, np.array([s.est_point for s in sets]), pos, rot)
        normals = to_base(links, np.array([s.est_normal for s in sets]), pos, rot,
                          points=False)
        res = self.checker.solve(q, w_hat, points, links, normals, self.weights)
        return PFEstimate(points, links, normals, res.forces, len(sets), res.error,
                          float(np.sqrt(res.objective)), single, started, removed)
