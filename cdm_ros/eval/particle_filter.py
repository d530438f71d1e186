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

import argparse
import time
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from cdm_ros.constants import (
    LOOP_PERIOD_S,
    SECOND_CONTACT_STEP,
    SIM_DT,
    TRAJECTORY_STEPS,
    WINDOW_STEPS,
)
from cdm_ros.dataset.validate import observer_noise_sigma
from cdm_ros.qp.checker import QPChecker, noise_weights
from cdm_ros.qp.exact import solve_single_batch
from cdm_ros.qp.friction_cone import pyramid
from cdm_ros.qp.projection import SurfaceContacts
from cdm_ros.qp.scoring import c_rmse, m_rmse
from cdm_ros.robot.contact_wrench import wrench_matrices
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import RobotSurface, to_base
from cdm_ros.robot.vec import tangent_basis

if TYPE_CHECKING:  # the simulation stack is only needed to evaluate
    from cdm_ros.estimation.dob import DisturbanceObserver
    from cdm_ros.sim.scenario import ScenarioSampler
    from cdm_ros.sim.simulator import Recording, Simulator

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
freedom; measured median 3.0 over settled windows), points a few mm to 1 cm off leave
e ~ 10 to several hundred (the friction cone follows the local face normal). Larger s
(2, 3) were measured worse: dual M-RMSE median 0.60 / 0.85 cm against 0.32 at s = 1
(12 + 12 trajectories), the single-contact error unchanged."""
ANNEAL_SCALE0 = 8.0
"""A new set's likelihood scale; it decays by ANNEAL_DECAY per iteration down to s
(reached after ~8 iterations). Why: at s = 1 the first weighting already keeps little
but the best initial mode; tempered, the next-best modes survive until the walk has
refined them (measured, 15 single-contact trajectories: 2 ended in a wrong mode 20-26
cm away without the annealing, none with it)."""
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
sigma_dob) stays above this for TRIGGER_UPDATES updates. Measured on simulated
trajectories: the true single contact leaves ~3 (rarely 10: the DOB lags a moving arm);
a converged filter ~3 to 6; two contacts explained by the best single surface point
leave 16 to several hundred (median ~160 over 18 dual trajectories) once the second
force has built up."""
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
drifts along the ambiguity (measured: up to 3 cm within the second phase)."""
PAIR_ROUNDS = 4
"""Active-set rounds of the exact batched n_c = 2 QP (`pair_qp`) before the rows left
get the full enumeration of the fixed contact's pyramid faces (exact either way; the
rounds only save time)."""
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
        # explain two contacts with one (measured: 2-3 cm in two updates).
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
        (measured before jumps and long steps: 2 of the first 10 dual trajectories
        had their first set on the true link's neighbour, 2.5 to 4 cm off); the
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


# --- batched n_c = 2 QP -------------------------------------------------------------


def _face_bases(faces: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bases (N, 3, 3) of the spans of pyramid faces (N,) of one pyramid with edges
    (m, 3), unused columns zero, and the mask (N, 3) of the used ones. Numbering: 0 the
    interior (R^3), 1..m facet j = face - 1 (e_j, e_j+1), m+1..2m edge j = face - 1 - m
    (e_j), 2m+1 the apex (no column)."""
    m = len(edges)
    faces = np.asarray(faces, dtype=int)
    basis = np.zeros((len(faces), 3, 3))
    used = np.zeros((len(faces), 3), dtype=bool)
    interior = faces == 0
    basis[interior], used[interior] = np.eye(3), True
    facet = (faces >= 1) & (faces <= m)
    j = faces[facet] - 1
    basis[facet, :, 0], basis[facet, :, 1] = edges[j], edges[(j + 1) % m]
    used[facet, :2] = True
    edge = (faces > m) & (faces <= 2 * m)
    basis[edge, :, 0], used[edge, 0] = edges[faces[edge] - 1 - m], True
    return basis, used


def _face_of(forces: np.ndarray, facets: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Face index (N,) (`_face_basis` numbering) holding each force (N, 3) of one
    pyramid with facet rows (m, 3): a guess for the active set, exact or not."""
    m = len(facets)
    scale = np.linalg.norm(forces, axis=1)
    active = (forces @ facets.T) <= tol * np.maximum(scale, 1e-300)[:, None]  # (N, m)
    count = active.sum(axis=1)
    first = np.argmax(active, axis=1)
    # Two active facets are j-1 and j about edge j (or m-1 and 0 about edge 0).
    edge = np.where(active[:, 0] & active[:, m - 1], 0, first + 1)
    face = np.where(count == 1, 1 + first, 0)
    face = np.where(count == 2, 1 + m + edge % m, face)
    return np.where(scale <= 1e-12, 2 * m + 1, face)


SCHUR_RIDGE = 1e-15
"""Relative ridge on the pair QP's Schur complement (times its trace): enough to keep a
candidate at the fixed contact's point (A2 = A1, singular) solvable; 1e-12 moved the
objective of a well-posed but ill-conditioned pair (cond(A) ~ 1e4) by 7e-7 relative."""


def pair_qp(kin: Kinematics, w_hat: np.ndarray, fixed: SurfaceContacts, candidates: SurfaceContacts,
            weights: np.ndarray, mu: float, n_edges: int, fixed_force: np.ndarray | None = None,
            max_rounds: int = PAIR_ROUNDS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (2) with n_c = 2 for K pairs (fixed contact, candidate k), exact, all at once.

    kin: Kinematics at q; fixed: one contact, candidates: K contacts (base_link);
    weights: W's diagonal (13,); mu, n_edges: the checker's pyramid. fixed_force (3,) N:
    where the fixed contact's force probably is (its face seeds the active set).
    Returns the weighted objectives ||W_hat - W*||^2_W (K,), the candidates' forces
    (K, 3) N and the fixed contact's forces (K, 3) N.

    Exact by faces of the fixed contact's pyramid P1. If the optimum has F1 in the
    relative interior of face phi of P1, it is also the optimum of the relaxed problem
    F1 in span(phi), F2 in P2 (the KKT conditions agree): eliminating F1 (a Schur
    complement, the same for all rows sharing phi) leaves a single-contact QP in F2,
    solved exactly by `solve_single_batch`. A row's solution is accepted when F1 is in
    P1 and no F1' in P1 does better with F2 held (one more exact single solve): block-
    wise optimal is optimal for a convex objective over a product of cones. Rows that
    fail retry with the face of that better F1' (an active-set step); after
    `max_rounds` the rest get all 2m + 2 faces, the best feasible one kept.
    """
    sw = np.sqrt(weights / weights.mean())  # row scaling: the checker's conditioning
    a1 = sw[:, None] * wrench_matrices(kin, fixed.links, fixed.points)[0]  # (13, 3)
    a2 = sw[None, :, None] * wrench_matrices(kin, candidates.links, candidates.points)
    b = sw * np.asarray(w_hat, dtype=float)
    k = len(candidates.points)
    e2, c2 = pyramid(-candidates.normals, mu, n_edges)
    e1, c1 = (x[0] for x in pyramid(-fixed.normals, mu, n_edges))
    a2t = np.swapaxes(a2, 1, 2)
    h22, h21 = a2t @ a2, a2t @ a1  # (K, 3, 3)
    h11, g1, g2 = a1.T @ a1, a1.T @ b, a2t @ b
    objective, f1, f2 = np.full(k, np.inf), np.zeros((k, 3)), np.zeros((k, 3))

    def relaxed(rows: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, ...]:
        """F1 in span(faces[i]), F2 in P2, for rows (n,): (F1, F2, objective, F1 in P1).
        One batch whatever the faces: unused basis columns are zero and get a unit
        pivot, so their coefficients come out zero."""
        basis, used = _face_bases(faces, e1)  # (n, 3, 3), (n, 3)
        bt = np.swapaxes(basis, 1, 2)
        sinv = np.linalg.inv(bt @ h11 @ basis + np.eye(3) * ~used[:, :, None])
        mix = h21[rows] @ basis  # (n, 3, 3): H21 B
        bg = (bt @ g1)  # (n, 3): B^T g1
        h22r = h22[rows] - mix @ sinv @ np.swapaxes(mix, 1, 2)
        # A candidate at the fixed contact's point (A2 = A1) makes the Schur complement
        # singular: a tiny relative ridge keeps the solve defined (SCHUR_RIDGE).
        ridge = SCHUR_RIDGE * np.trace(h22[rows], axis1=1, axis2=2)
        h22r = h22r + np.eye(3) * ridge[:, None, None]
        g2r = g2[rows] - (mix @ (sinv @ bg[..., None]))[..., 0]
        x2 = solve_single_batch(h22r, g2r, e2[rows], c2[rows])
        coef = (sinv @ (bg - (np.swapaxes(mix, 1, 2) @ x2[..., None])[..., 0])[..., None])
        x1 = (basis @ coef)[..., 0]
        r = b[None] - x1 @ a1.T - (a2[rows] @ x2[..., None])[..., 0]
        feasible = np.all(x1 @ c1.T >= -1e-9 * np.maximum(
            np.linalg.norm(x1, axis=1), 1.0)[:, None], axis=1)
        return x1, x2, np.sum(r * r, axis=1), feasible

    face = np.full(k, 0 if fixed_force is None else
                   int(_face_of(np.asarray(fixed_force, float)[None], c1)[0]))
    todo = np.arange(k)
    for _ in range(max(int(max_rounds), 1)):
        if len(todo) == 0:
            break
        x1, x2, obj, feasible = relaxed(todo, face)
        # The best F1 with F2 held: (x1, x2) is optimal iff that does not beat x1.
        n = len(todo)
        g = g1[None] - (np.swapaxes(h21[todo], 1, 2) @ x2[..., None])[..., 0]
        y1 = solve_single_batch(np.broadcast_to(h11, (n, 3, 3)), g,
                                np.broadcast_to(e1, (n, *e1.shape)),
                                np.broadcast_to(c1, (n, *c1.shape)))
        ry = b[None] - y1 @ a1.T - (a2[todo] @ x2[..., None])[..., 0]
        obj_y = np.sum(ry * ry, axis=1)
        done = feasible & (obj <= obj_y + 1e-12 * (1.0 + obj_y))
        objective[todo[done]], f1[todo[done]], f2[todo[done]] = obj[done], x1[done], x2[done]
        todo, face = todo[~done], _face_of(y1[~done], c1)  # retry on y1's face
    if len(todo):  # full enumeration of P1's faces for the rest: exact
        n_faces = 2 * len(e1) + 2
        x1, x2, obj, feasible = relaxed(np.repeat(todo, n_faces),
                                        np.tile(np.arange(n_faces), len(todo)))
        obj = np.where(feasible, obj, np.inf).reshape(len(todo), n_faces)
        pick = np.argmin(obj, axis=1) + n_faces * np.arange(len(todo))
        objective[todo], f1[todo], f2[todo] = obj.reshape(-1)[pick], x1[pick], x2[pick]
    return objective * weights.mean(), f2, f1


# --- evaluation (Exp. #3 style) ---------------------------------------------------


def localization_errors(est_points: np.ndarray, truth: np.ndarray
                        ) -> tuple[float, np.ndarray]:
    """M-RMSE-style and C-RMSE-style errors (m) of a single solution.

    est_points (n_e, 3), truth (n_t, 3), base_link. M: the mean over true contacts of
    the distance to the nearest estimated contact (`qp.scoring.m_rmse` with the
    estimate as the samples). C (n_t,): per true contact, in the truth's order, the
    distance to its estimate under the one-to-one assignment with the lowest total
    distance (`qp.scoring.c_rmse` with the estimate as the centres); where the filter
    gives fewer contacts than there are, each true contact takes its nearest estimate.
    """
    est = np.asarray(est_points, float).reshape(-1, 3)
    truth = np.asarray(truth, float).reshape(-1, 3)
    if len(est) >= len(truth):
        c = c_rmse(est, truth)[0]
    else:
        c = np.linalg.norm(truth[:, None] - est[None], axis=2).min(axis=1)
    return m_rmse(est, truth), c


def simulate_windows(sampler: ScenarioSampler, simulator: Simulator,
                     observer: DisturbanceObserver, rng: np.random.Generator,
                     n_contacts: int | None = None
                     ) -> tuple[Recording, np.ndarray, np.ndarray]:
    """One simulated trajectory as the filter sees it: the recording, q (16, 7) rad and
    the DOB's W_hat (16, 13) at WINDOW_ENDS. n_contacts: 1 or 2 to redraw scenarios
    until one has that many contacts (contact 1 from step 0, contact 2 from 150)."""
    while True:
        scenario = sampler.sample(rng)
        if n_contacts is None or len(scenario.contacts) == n_contacts:
            break
    rec = simulator.rollout(scenario, rng)
    w = observer.run(rec.q, rec.qd, rec.tau_joint, rec.wrench_mount)
    return rec, rec.q[WINDOW_ENDS], w[WINDOW_ENDS]


def evaluate(n_single: int = 30, n_dual: int = 30, seed: int = 0,
             n_particles: int = DEFAULT_N_PARTICLES) -> dict:
    """Exp. #3-style numbers of the filter at the last window, on n_single single-
    and n_dual dual-contact simulated trajectories (scenarios drawn with `seed`, the
    filter seeded with it too): M-RMSE and C-RMSE (cm, median and mean), how often the
    estimate has the true n_c, second-set starts, and the time per update (ms)."""
    from cdm_ros.estimation.dob import DisturbanceObserver
    from cdm_ros.sim.scenario import ScenarioSampler
    from cdm_ros.sim.simulator import Simulator, contact_truth

    sampler, sim, dob, kin = ScenarioSampler(), Simulator(), DisturbanceObserver(), Kinematics()
    pf = ContactParticleFilter(n_particles=n_particles, seed=seed)
    rng = np.random.default_rng(seed)
    out: dict = {}
    times: dict[int, list[float]] = {1: [], 2: []}  # by the sets the update ran with
    for name, n_traj, n_c in (("single", n_single, 1), ("dual", n_dual, 2)):
        m_err, c_err, n_ok, starts, early = [], [], 0, [], 0
        for _ in range(n_traj):
            rec, qs, ws = simulate_windows(sampler, sim, dob, rng, n_c)
            pf.reset()
            ests = []
            for q, w in zip(qs, ws):
                n_sets, t0 = pf.n_sets, time.perf_counter()
                ests.append(pf.update(q, w))
                times[n_sets].append(time.perf_counter() - t0)
            truth = contact_truth(rec, int(WINDOW_ENDS[-1]), kin)[1]
            m, c = localization_errors(ests[-1].points_base, truth)
            m_err.append(m)
            c_err.append(c)
            n_ok += ests[-1].n_c == n_c
            started = [int(WINDOW_ENDS[i]) for i, e in enumerate(ests) if e.started_second]
            starts.append(started[0] if started else -1)
            early += any(s < SECOND_CONTACT_STEP for s in started)
        c_arr = np.array(c_err)
        out[name] = {
            "trajectories": n_traj,
            "m_rmse_cm_median": 100 * float(np.median(m_err)),
            "m_rmse_cm_mean": 100 * float(np.mean(m_err)),
            "m_rmse_cm_max": 100 * float(np.max(m_err)),
            "c_rmse_cm_median": (100 * np.median(c_arr, axis=0)).round(3).tolist(),
            "c_rmse_cm_mean": (100 * np.mean(c_arr, axis=0)).round(3).tolist(),
            "n_c_correct": n_ok,
            "second_set_started_before_150": early,
            "first_start_step": starts,
        }
    for key, t in (("update_ms", times[1] + times[2]), ("update_ms_one_set", times[1]),
                   ("update_ms_two_sets", times[2])):
        t = 1e3 * np.array(t)
        out[key] = {"median": float(np.median(t)), "mean": float(t.mean()),
                    "p95": float(np.percentile(t, 95)), "n": len(t)}
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--single", type=int, default=30)
    parser.add_argument("--dual", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--particles", type=int, default=DEFAULT_N_PARTICLES)
    args = parser.parse_args(argv)
    res = evaluate(args.single, args.dual, args.seed, args.particles)
    for name in ("single", "dual"):
        r = res[name]
        print(f"{name}: {r['trajectories']} trajectories, M-RMSE median "
              f"{r['m_rmse_cm_median']:.2f} cm, mean {r['m_rmse_cm_mean']:.2f} cm, "
              f"max {r['m_rmse_cm_max']:.2f} cm; "
              f"C-RMSE median {r['c_rmse_cm_median']} cm, mean {r['c_rmse_cm_mean']} cm; "
              f"n_c correct {r['n_c_correct']}/{r['trajectories']}; second set before "
              f"step {SECOND_CONTACT_STEP}: {r['second_set_started_before_150']}; "
              f"first start steps {r['first_start_step']}")
    for key in ("update_ms", "update_ms_one_set", "update_ms_two_sets"):
        u = res[key]
        print(f"{key}: median {u['median']:.1f} ms, mean {u['mean']:.1f} ms, "
              f"p95 {u['p95']:.1f} ms over {u['n']} updates")


if __name__ == "__main__":
    main()
