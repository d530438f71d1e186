"""CDM samples polished by physics: which samples to refine, and the refined output.

Single contact (predicted n_c = 1): the samples are projected onto the nearest link,
slid along their links by `SurfaceRefiner` (all of them by default; with `m_single` fewer,
the best by friction-cone QP score). Dual contact: `m` pairs are refined jointly, found
by `second_contact.SecondContactSearch` (the anchor with the points that best complete
it; without an anchor the pair search, or the k-means pairing when it is off). Each
candidate ends in its own local minimum, so distinct modes stay distinct. Contacts known
from history (an `Anchor`, a remembered pair) join the candidates (`RefiningEngine`).
The output keeps the refined points as the samples (m_single or 2m of them, plus any
from history), their residuals and force estimates, and the friction-cone QP of the best
candidate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from cdm_ros.constants import FORCE_PRIOR_N_PER_S, N_SAMPLES, SIM_DT, WINDOW_STEPS
from cdm_ros.estimation.dob import step_share
from cdm_ros.estimation.innovation import OnsetStatistic
from cdm_ros.inference.engine import ContactEstimate
from cdm_ros.inference.line_of_action import base_line, pushing_entries
from cdm_ros.inference.second_contact import (
    PAIR_SEARCH,
    PAIR_SEARCH_POINTS,
    SEARCH_POINTS,
    Pool,
    SecondContactSearch,
    kmeans_pairs,
)
from cdm_ros.inference.surface_refiner import ForcePrior, Refined, SurfaceRefiner, past
from cdm_ros.inference.tracked import NO_FORCE, Anchor, away_from_last, force_jump
from cdm_ros.inference.two_instants import refine_two_instants
from cdm_ros.qp.checker import QPChecker, QPResult, noise_weights
from cdm_ros.qp.friction_cone import pyramid
from cdm_ros.qp.projection import SurfaceContacts
from cdm_ros.robot.contact_wrench import BASE_F, wrench_matrices
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import to_base, to_link
from cdm_ros.sensor_noise import DEFAULT_NOISE, SensorNoise

DEFAULT_REFINED = 96
"""Pairs refined per dual-contact inference (the k-means pairing, used only without the
pair search, pairs at most the smaller cluster's size).
Why 96: where a family of pairs explains the wrench, more refined pairs cover more of
it, and the published cloud takes a spread cover of them (`_spread_cloud`): Table I
steady-dual is better with 96 than 48 or 64, 128 adds nothing, and each doubling costs
about a fifth more refinement time; figures: docs/eval/settings.md#refined-pairs."""
DEFAULT_REFINED_ANCHORED = 48
"""Pairs refined per dual-contact inference whose contact 1 is anchored (from history
or the window's oldest sample): contact 1 is known, so the pairs differ in contact 2
alone and fewer cover it. Why 48, not `DEFAULT_REFINED`'s 96: validation transition
windows are as good or better (seed 903 0.70 -> 0.68 cm), Table III the same, in less
time; figures: docs/eval/settings.md#refined-pairs."""
MAX_REFINED = 4 * N_SAMPLES
"""Most pairs `cdm eval --refined-pairs` takes (each refined pair costs time; 128
gave no more than 96)."""
DEFAULT_REFINED_SINGLE = N_SAMPLES
"""Candidates refined per single-contact inference: all of them. Fewer, chosen by the QP
score, leave the true contact's basin unvisited when the best-scored samples sit on a
neighbouring link, and refining all costs little more (vectorised over candidates);
figures: docs/eval/settings.md#refined-single-contact-candidates."""
ANCHOR_PRIOR_M = 0.003
"""Prior (m) of an anchored contact 1: about the error of a refined single contact."""
ANCHORED_SECOND_PRIOR_M = 0.03
"""Prior (m) of the second contact when contact 1 is anchored; chosen as the best Table
III M-RMSE against 1 cm and no prior (docs/eval/settings.md#anchored-second-prior).
Pairs without an anchor have no point prior: in dual windows one contact's wrench is
often explained as well along a family of pairs, and a prior around the starts holds
the refined pairs off the truth (docs/eval/settings.md#unanchored-pairs)."""
# The dual-contact levers below (and FORCE_PRIOR_N_PER_S, cdm_ros.constants) were chosen
# on validation seeds 900 and 901, clean and varying-force worlds (`cdm_ros.sim.world`),
# each lever off with the others on, never on the evaluation seeds (`cdm eval` refuses
# seeds < 1000). How, and the figures: docs/eval/settings.md#dual-contact-levers.
SINGLE_RESIDUAL_MAX = 10.0
"""A single estimate with a larger best residual (noise-weighted norm) is refined as dual.
The rule: above the 99th percentile of the best refined single contact's residual on
single-contact windows (clean and varying force), below the least residual of dual
windows the classifier read as single, on validation seed 900;
figures: docs/eval/settings.md#single-residual-max."""
DUAL_RESIDUAL_MIN = 2.0
"""A dual estimate whose best single-contact refinement leaves less (noise-weighted
norm) is single. The rule: above the 90th percentile of that residual on single-contact
windows the classifier read as dual (varying force), below the 10th percentile on
transition-dual windows (a second contact just begun), on validation seed 900;
figures: docs/eval/settings.md#dual-residual-min."""
CHECK_SINGLE_CANDIDATES = 8
"""Samples (the best by the single-contact cone QP) refined as one contact to check a
dual estimate (`dual_residual_min`)."""
DUAL_CHECK_ABOVE = 4.0
"""With `dual_gain`, a single estimate whose best objective is above this is also
refined as dual."""
DUAL_GAIN = 0.03
"""Default `dual_gain`: of the gains tried on validation seed 901, the larger that
improves Table III without adding Table I single-contact failures (0.1 adds some);
figures: docs/eval/settings.md#dual-gain."""

TRACKED_DUAL_GAIN = 0.3
"""Default `tracked_dual_gain`: with a pair tracked, two contacts are kept when they
lower the objective of one by this factor (DUAL_GAIN without a pair); validation seeds
900-904: docs/eval/settings.md#count-from-history."""
ONSET_GAIN = 0.3
"""Default `onset_gain`: the anchored pair is kept when it lowers the single contact's
objective by this factor; same validation."""


LINE_PICK = -3
"""`RefinedEstimate.source_indices` of a candidate from the line of action."""

EDGE_FACES = 8
"""`edge_normals`: the faces (nearest centres) whose normals a single candidate's cone
may take."""
EDGE_RADIUS_M = 0.005
"""`edge_normals`: only faces whose centres lie this near the point: about the refined
point's error, so the true contact's face is among them."""

CONFIDENT_DUAL_P = 0.95
"""With `keep_confident_duals`, a dual estimate with at least this classifier probability
is not checked as single. On validation seeds 901 / 902 the single-contact windows the
classifier called dual had p_dual 0.54-0.86; steady-dual windows that the check made
single had up to 1.00; only where the window's force is steady (`steady_force`):
docs/eval/settings.md#confident-duals."""
STEADY_FORCE_CHANGE = 0.05
"""With `keep_confident_duals`, a window's base force is steady when its first and last
samples differ by less than this fraction of the last one's magnitude (validation seed
901: confident duals in steady dual contact median 1.1 %; single contacts whose force
drifts, read as dual, 13 % or more in nine of ten)."""


def steady_force(window: np.ndarray) -> bool:
    """Whether the base force F_ext of a window (T, 13) of DOB estimates, oldest first,
    changed by less than STEADY_FORCE_CHANGE between its first and last samples."""
    first, last = window[0, BASE_F], window[-1, BASE_F]
    return float(np.linalg.norm(last - first)) < STEADY_FORCE_CHANGE * float(
        np.linalg.norm(last))


FIXED_POINT_MAX = 30.0
"""`fixed_point_check`: the squared noise-weighted residual, summed over a window's oldest
and newest samples, below which one contact at one point of its link (a force of its
own at each sample) explains the window. Validation seeds 901-903: the clean dual
windows one contact explained at their end summed 40-780, the varying-force world's
single contacts (forces that drift and ramp in) at most 10 in 199 of 201 checked
windows, 40 and 76 in two (the one at 40 not a confident dual);
docs/eval/settings.md#fixed-point-check."""

SINGLE_SEARCH_STARTS = 8
"""With `single_search`, the surface points (of the projected samples and the search
points) with the lowest single-contact least-squares residual that are refined."""


def count_check_settings(on: bool, history: bool = True) -> dict[str, float | None]:
    """Refinement's keyword arguments of the count check (`single_residual_max`,
    `dual_residual_min`, `dual_gain`, and with `history` its use of the tracked
    contacts, `tracked_dual_gain` and `onset_gain`): their defaults when on, None (off)
    otherwise."""
    from_history = on and history
    return {"single_residual_max": SINGLE_RESIDUAL_MAX if on else None,
            "dual_residual_min": DUAL_RESIDUAL_MIN if on else None,
            "dual_gain": DUAL_GAIN if on else None,
            "tracked_dual_gain": TRACKED_DUAL_GAIN if from_history else None,
            "onset_gain": ONSET_GAIN if from_history else None}


SWITCH_COST = 2.0
"""Default `switch_cost` (noise-weighted squared residual units), for single contacts
only: chosen on validation seed 901 as the best Table III M-RMSE and C-RMSE-1 (on pairs
it costs C-RMSE-2); figures: docs/eval/settings.md#switch-cost."""
WINDOW_ANCHOR_NULL = 20.0
"""A window's oldest sample is in contact when its noise-weighted norm is above this
(twice SINGLE_RESIDUAL_MAX: a contact that one point explains, clearly not noise)."""
NEWEST_ONSET_MIN = 8.0
"""`newest_onset`: the noise-weighted norm of the base F/T innovation at a window's
newest sample (`cdm_ros.estimation.innovation`: a chi with 6 degrees of freedom, median
2.4, where nothing changed) from which a single estimate is taken to be dual: a contact
began at that sample, which the DOB cannot see yet. Validation seeds 901 / 902: at
most 4.4 over 851 clean single windows, 6.5 in the varying-force world's (forces that
drift), 4.4 with the model's errors; 9.6-44 at most new contacts the DOB had missed;
docs/eval/settings.md#newest-sample-onsets."""
WINDOW_ANCHOR_FLAT_STEPS = 10
WINDOW_ANCHOR_FLAT = 3.0
"""The window's first WINDOW_ANCHOR_FLAT_STEPS samples are settled when they change by
less than this (noise-weighted norm); `settled_onset` keeps that bound on shorter spans."""
WINDOW_ANCHOR_EARLY_STEPS = 3
"""The shortest span of the window's first samples that `settled_onset` tries (a second
contact that began within the first WINDOW_ANCHOR_FLAT_STEPS samples leaves them)."""


def settled_onset(window: np.ndarray, sigma: np.ndarray) -> bool:
    """Whether a window's oldest sample holds its contacts' full wrench, not a DOB still
    rising to an onset just before the window. window (T, 13) DOB estimates, oldest
    first; sigma (13,) the noise per channel.

    After an onset the DOB closes a share rise(j) of the gap in j samples (`step_share`,
    its slowest channel); a change c_j over the first j samples then means a
    gap of c_j / rise(j) at the oldest one. Settled when, over some span of j =
    WINDOW_ANCHOR_EARLY_STEPS..WINDOW_ANCHOR_FLAT_STEPS samples, that gap is below the
    one WINDOW_ANCHOR_FLAT allows over the longest: a second contact that began within
    the first samples moves the later ones, not the first few."""
    spans = np.arange(WINDOW_ANCHOR_EARLY_STEPS, WINDOW_ANCHOR_FLAT_STEPS + 1)
    rise = step_share(spans).min(axis=1)
    change = np.linalg.norm((window[spans] - window[0]) / sigma, axis=1)
    return bool((change / rise).min() < WINDOW_ANCHOR_FLAT / rise[-1])


@dataclass
class RefinedEstimate:
    """A ContactEstimate after refinement (base_link, m and N)."""

    samples_base: np.ndarray
    """(m * n_c, 3) refined points, candidate-major, best candidate first (pairs stay
    adjacent for n_c = 2)."""
    n_contacts: int
    centers_base: np.ndarray
    """(n_c, 3) the best candidate's points (lowest residual)."""
    residuals: np.ndarray
    """(m,) noise-weighted residual norm of each candidate (best first)."""
    forces_base: np.ndarray
    """(m, n_c, 3) N least-squares forces of each candidate."""
    best: QPResult
    """Friction-cone QP of the best candidate (forces inside the cone)."""
    latency_ms: float
    """Refinement time alone."""
    source_indices: np.ndarray
    """(m, n_c) index of the CDM sample each refined point started from, or where else
    it did: -1 a point from history (the anchor, a tracked contact), -2 a fixed surface
    search point, LINE_PICK (-3) an entry of the line of action."""
    best_links: np.ndarray
    """(n_c,) link of each point of the best candidate."""
    best_forces_base: np.ndarray
    """(n_c, 3) N least-squares forces of the best candidate."""
    best_force_std_n: np.ndarray
    """(n_c,) N standard deviation of those forces (sensor noise alone, per component)."""
    cloud_base: np.ndarray
    """(n_p, 3) the published cloud, base_link, every point on the robot's surface: of a
    single estimate (or with `spread_cloud` off), every CDM sample projected onto its
    (SDF-nearest) link with the refined points in place of the samples they started
    from (`merged_cloud` of the projected samples); of a dual one, a spread cover of
    the refined pairs that explain the wrench about as well as the best, then the
    projected samples farthest from them (`_spread_cloud`)."""
    degraded: bool = False
    """A deadline stopped the refinement's iterations early (the best so far is used)."""

    def merged_cloud(self, samples_base: np.ndarray) -> np.ndarray:
        """The n_p samples with the refined points in place of their starting samples
        (of several candidates from one sample, the best-ranked's); the other refined
        points (from the anchor, search points, line entries, or a sample already
        placed) replace the samples farthest from every refined point, the best
        candidates' first, as many as there are samples left, skipping those within
        CLOUD_DUPLICATE_M of a point already placed."""
        return _merged_cloud(samples_base, self.source_indices, self.samples_base)


CLOUD_DUPLICATE_M = 0.002
"""A refined point this close to one already in the published cloud takes no slot (pairs
of one family often refine to the same points; the sample kept covers more). Why 2 mm:
on validation seeds 901-904 it lowers Table I steady-dual M-RMSE (5 mm a little more,
but it costs single-contact precision); figures: docs/eval/settings.md#published-cloud."""


def _squared_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, k) squared distances between points a (n, 3) and b (k, 3), by one product
    (a tenth of the time of the differences' norms for the cloud's 64 x 96; its rounding,
    ~1e-16 m^2, is far below the (2 mm)^2 it is compared with)."""
    return (a * a).sum(1)[:, None] + (b * b).sum(1)[None] - 2.0 * a @ b.T


def _merged_cloud(samples_base: np.ndarray, source_indices: np.ndarray,
                  refined_base: np.ndarray) -> np.ndarray:
    """See `RefinedEstimate.merged_cloud`: samples (n_p, 3), source_indices (m, n_c),
    refined points (m * n_c, 3), base_link."""
    cloud = np.array(samples_base, dtype=float, copy=True)
    src = source_indices.ravel()
    # A sample that started several candidates (the pair search pairs one start with
    # many partners) holds the best-ranked one's point; the others are placed as extras.
    in_place = np.zeros(len(src), dtype=bool)
    from_sample = np.flatnonzero(src >= 0)
    in_place[from_sample[np.unique(src[from_sample], return_index=True)[1]]] = True
    cloud[src[in_place]] = refined_base[in_place]
    if in_place.all():
        return cloud
    gap = _squared_distances(cloud, refined_base).min(1)
    gap[src[in_place]] = -np.inf  # never taken as free slots
    free = len(cloud) - int(in_place.sum())
    slots = iter([*np.argsort(gap)[::-1][:free],  # the unrefined samples, farthest first
                  *dict.fromkeys(src[in_place][::-1])])  # then refined, worst-ranked first
    owner = dict(zip(src[in_place].tolist(), np.flatnonzero(in_place).tolist()))
    extras = np.flatnonzero(~in_place)  # ranks, best first
    close = _squared_distances(refined_base[extras], refined_base) < CLOUD_DUPLICATE_M**2
    placed = set(np.flatnonzero(in_place).tolist())
    for rank, near in zip(extras.tolist(), close):
        if not placed.isdisjoint(np.flatnonzero(near).tolist()):
            continue  # the same point again: the sample it would replace says more
        slot = next(slots, None)
        if slot is None or owner.get(slot, rank) < rank:
            break  # no slot left, or it holds a better-ranked refined point: keep it
        cloud[slot] = refined_base[rank]
        placed.add(rank)
    return cloud


SPREAD_RESIDUAL_GAP = 4.0
"""A refined pair whose squared residual (`Refined.residual`, noise-weighted) is within
this of the best pair's is as plausible as it (a likelihood ratio of e^-2 at most): its
points may join a dual estimate's published cloud (`_spread_cloud`)."""
TWO_INSTANT_GAP = 21.0
"""`two_instants`: a pair refined against the window's oldest and newest samples whose
summed squared residual is within this of the best pair's joins the published cloud's
cover (`_spread_cloud`). Wide: the family that explains one instant to the noise spans a
wide range of two-instant costs, and the cover keeps its spread where that is flat
(docs/eval/settings.md#two-instant-pairs)."""
TWO_INSTANT_CHANGE_MAX = 69.0
"""`two_instants`: the window's change |(W_new - W_old) / sigma| (sensor noise units)
above which its pairs are not refined against both instants: a second contact whose
DOB estimate still rises steeply through the window (begun up to ~15 ms before it)
fitted worse with a free scale than with the newest sample alone, on every validation
seed (docs/eval/settings.md#two-instant-pairs)."""
TWO_INSTANT_FIT_MAX = 2.0
"""`two_instants`: the best two-instant pair's cost (summed squared residual, sensor noise
units) above which the newest sample's cover is published instead: where the forces
turned between the two instants (a hand that pushes and slides, the varying-force
world) no pair of fixed points with scaled forces explains both, and the pairs fitted
to both are then worse than those of the newest sample (9 in 10 clean validation
windows fit below it; docs/eval/settings.md#two-instant-pairs)."""


def _spread_cloud(samples_base: np.ndarray, pairs_base: np.ndarray,
                  residual: np.ndarray, gap: float = SPREAD_RESIDUAL_GAP,
                  leading: int = 1) -> np.ndarray:
    """The published cloud of a dual estimate (n_p, 3) base_link: the best pair's two
    points, then the points of the pairs within `gap` (SPREAD_RESIDUAL_GAP) of its squared
    residual, each the farthest from those already taken (farthest-point selection,
    down to CLOUD_DUPLICATE_M), then the projected samples, the farthest from the cloud
    first. samples_base (n_p, 3); pairs_base (m, 2, 3), best first; residual (m,)
    (noise-weighted norm); gap: in squared residual units; leading: how many of the
    first pairs are published before the cover whatever their residuals (the best).

    Where a family of pairs explains the wrench about as well (two contacts on
    neighbouring links slide along a valley of the residual), the best-ranked pairs
    crowd one part of it; a spread cover of the family puts a point near the truth
    wherever in it the truth lies, and the samples left cover what no pair explains."""
    n_p = len(samples_base)
    plausible = residual**2 <= residual[0] ** 2 + gap
    plausible[:leading] = True  # the best pair is published whatever its residual (NaN too)
    points = pairs_base[plausible].reshape(-1, 3)  # the leading pairs' first
    taken = list(range(2 * leading))
    gap = _squared_distances(points, points[taken]).min(1)
    gap[taken] = -np.inf
    while len(taken) < n_p:
        i = int(np.argmax(gap))
        if not gap[i] >= CLOUD_DUPLICATE_M**2:
            break  # every point left repeats one taken
        taken.append(i)
        gap = np.minimum(gap, _squared_distances(points, points[i:i + 1])[:, 0])
        gap[i] = -np.inf
    cloud = points[taken]
    free = n_p - len(cloud)
    if free:
        far = np.argsort(_squared_distances(samples_base, cloud).min(1))[::-1][:free]
        cloud = np.vstack([cloud, samples_base[np.sort(far)]])
    return cloud


@dataclass
class _Verdict:
    """`Refinement._count`'s answer: how many contacts, and from what."""

    n_contacts: int
    trial_gain: float | None
    """A dual count kept only if the pair's objective is below this times the single's
    (None: the count stands)."""
    anchor: Anchor | None
    """Contact 1 for the pair: the one from history, or the window's."""
    single: tuple[Refined, _Candidates, np.ndarray] | None
    """The single-contact refinement (refined, candidates, objectives), when one ran."""


@dataclass
class _Candidates:
    """Candidates to refine: m of n_c contacts each (base_link)."""

    pick: np.ndarray
    """(m, n_c) the CDM sample each point starts from (-1: the anchor)."""
    links: np.ndarray
    """(m, n_c)"""
    points: np.ndarray
    """(m, n_c, 3) m, on the surface."""
    normals: np.ndarray
    """(m, n_c, 3) outward unit normals."""
    prior_m: np.ndarray | None
    """(n_c,) prior std per contact (m), or None."""
    force_prior: ForcePrior | None = None
    """Prior on the forces of contacts remembered from history, or None."""
    tracked: bool = False
    """The last candidate is the contacts remembered from history (`_with_tracked`)."""


class Refinement:
    """Selects candidates from a ContactEstimate and refines them.

    m: pairs refined for a dual estimate without an anchor (the pair search's);
    m_anchored: with one (contact 1 from history or the window); m_single: candidates
    for a single estimate.
    single_residual_max: None (off), or the residual (`Refined.residual`) above which a
    single-contact estimate is taken to be dual and refined as such (default
    SINGLE_RESIDUAL_MAX).
    dual_residual_min: None (off), or the residual (default DUAL_RESIDUAL_MIN) below
    which a dual-contact estimate is taken to be single: it is first refined as one
    contact, and published as such when that explains the wrench down to this (the
    classifier reads a force that changes within the window as a second contact's
    onset).
    noise: the sensor noise the residuals are weighted with: the QP weights of the
    best candidate (1/sigma^2) and, unless `refiner` is given (it keeps its own), the
    refiner's. Default: the simulated Gen3's sensors (`cdm_ros.sensor_noise`).
    force_prior_n_per_s: None (off), or the growth (N per second of age) of the standard
    deviation of a remembered contact force: an anchored or tracked contact keeps its
    force, N(F_remembered, sigma^2 + (rate * age)^2) per component, so the pair solve
    sees the rest of the wrench as the other contact's. A force that changes faster
    than the rate is pulled back towards the remembered one (default
    FORCE_PRIOR_N_PER_S, chosen with forces that vary too; `cdm eval --force-prior`).
    search_points: 0, or (default SEARCH_POINTS) the size of a fixed area-uniform set
    of touchable surface points that join the samples as starting points of an
    anchored dual estimate's second contact (the samples may all miss its basin; with
    the anchor's force known the rest of the wrench points to it).
    cone_select: True (default): the best candidate is the one with the lowest
    friction-cone QP objective (plus its priors), not the lowest unconstrained
    residual: a point on the far side of the force's line of action, or a pair of
    contacts, often explains a wrench equally well with forces that pull, which no
    hand can.
    dual_gain: None (off), or (default DUAL_GAIN) the factor by which two contacts must
    lower the objective of a single estimate that one contact explains poorly (above
    DUAL_CHECK_ABOVE, with forces that push) for the estimate to become dual: a
    likelihood-ratio check, for the second contacts whose wrench one contact fits
    only by pulling.
    tracked_dual_gain: None (`dual_gain` always), or (default TRACKED_DUAL_GAIN) the
    `dual_gain` of a single estimate while a pair is tracked (the latest estimate was
    dual): two contacts that history holds are not dropped for one window that the
    classifier reads as single, unless they explain it no better than one.
    onset_gain: None (off), or (default ONSET_GAIN): with an anchor whose force is
    remembered, a dual estimate that one contact explains (`dual_residual_min`) is
    refined as dual too when that contact's force jumped from the anchor's
    (`force_jump`), and stays dual when the anchored pair lowers its objective by this
    factor: the first milliseconds of a second contact, or two contacts a few cm apart
    across a joint, read as one contact whose force jumped, and the remembered force
    tells them apart. Without history, a single estimate, or a dual one that one
    contact explains, whose window shows a second onset (`_anchor_from_window` finds
    contact 1 in its settled oldest samples) is refined as dual from that anchor too,
    under the same gain: a contact begun 1-2 ms before the window's end is 10-19 % seen
    by the DOB, and two contacts on neighbouring links often sum to what one contact
    between them explains, but the increment is the new contact's alone.
    switch_cost: the objective a single-contact candidate pays for not being the
    tracked contact (the point remembered from history, refined again): the same
    wrench is often explained about as well elsewhere (a force's line of action crosses the robot at
    more than one point that can push), and without it the estimate flips between the
    two with the noise. 0 = off.
    pair_search: 0 (off), or (default PAIR_SEARCH) how many spread-out samples are tried
    as contact 1 of a dual estimate without an anchor, each paired with every sample and
    the first `pair_search_points` search points as contact 2; the m pairs that explain
    the wrench best (least squares) are refined instead of the k-means pairing (which
    pairs samples blindly, and the samples often miss contact 2's basin).
    pushing_first: True (default): the pair search ranks the pairs whose least-squares
    forces push into the surface before those that pull (`SecondContactSearch`).
    window_anchor: True (default): a dual estimate without an anchor from history takes
    contact 1 from the window's oldest sample when one contact explains it (`window`
    of __call__: a window in which the second contact begins).
    single_search: True (default): before a single estimate is taken to be dual for
    its residual (`single_residual_max`), the surface is searched for one contact (the
    SINGLE_SEARCH_STARTS surface points, projected samples and `search_points`, that
    explain the wrench best alone, refined); when one explains it below
    `dual_residual_min` (the rule that makes a dual estimate single), the estimate
    stays single with those candidates: the samples had all missed the contact's basin.
    line_search: True (default): the points where the base wrench's line of action
    enters the touchable surface with its force pushing (`line_of_action`) join a
    single estimate's candidates (pick LINE_PICK), and with an anchor whose force is
    remembered, those of the wrench left once that force is taken out join the starts
    of contact 2. One force explains the base wrench from anywhere on its line, so
    CDM's samples may cover one of these points and miss the one it is (a shell that is
    not convex, like the bracelet's, has two on one link, 6-8 cm apart, that no sensor
    here tells apart: both are then in the published cloud).
    check_line_entries: True (default; with `line_search`): without history (no anchor,
    no tracked pair), the line of action's entries join the CHECK_SINGLE_CANDIDATES
    samples that check a dual estimate as single (`dual_residual_min`): a classifier
    unsure of a single contact on the wrist drew samples whose best by the single QP
    all missed its basin, and the dual estimate stood. With history the tracked contacts
    are candidates already, and the entries made pairs whose forces vary single
    (docs/eval/settings.md#line-of-action).
    edge_normals: True (default): a single candidate whose force the friction cone cuts
    is scored again with the cone of each face around it (EDGE_FACES within
    EDGE_RADIUS_M), the lowest kept (and its normal); a pair that could win, with each
    contact's normal the one of those faces its force pushes most squarely into
    (`_aligned_normals`). The shells are faceted: near an
    edge a refined point a few mm from the contact sits on a face whose normal differs
    by tens of degrees from the contact's own, and a true force near its cone's rim is
    then outside that face's cone: the true contact's basin scored as if it pulled.
    spread_cloud: True (default): a dual estimate publishes the best pair's points, a
    farthest-point cover of the points of the pairs whose squared residual is within
    SPREAD_RESIDUAL_GAP of the best's, and the projected samples farthest from those
    (`_spread_cloud`); False: the refined points in the places of the samples they
    started from, by rank (`merged_cloud`). Two contacts on neighbouring links often
    leave a family of pairs that explain the wrench equally well, and the best-ranked
    pairs crowd one part of it.
    fixed_point_check: True (default): a dual estimate checked as single
    (`dual_residual_min`) stays dual when no single candidate that explains the
    window's newest sample also explains its oldest, at the same point of its link
    (`_fixed_point_explains`): one contact stays at one point while its force
    changes, but two contacts whose sum one contact between them explains at one
    instant leave the window's other samples unexplained (a second onset inside the
    window, or forces that change differently).
    two_instants: True (default): a dual estimate without history (no anchor, no tracked
    pair) in a window that changes by less than TWO_INSTANT_CHANGE_MAX refines its pairs
    again against the window's oldest sample at its own joint angles and the newest
    (`refine_two_instants`: the same two points of their links, each force scaled at the
    oldest), and, when the best of them fits both within TWO_INSTANT_FIT_MAX, its
    published cloud is the newest sample's best pair, the best of both instants and the
    spread cover of those (TWO_INSTANT_GAP): the best pair, its forces and QP (the
    markers) stay the newest sample's. The family of pairs that
    explains one instant does not explain the other where the robot moved or a contact's
    force rose between them.
    newest_onset: True (default): a single estimate (whatever the rules above made it,
    or a dual one they only try) is dual when the base F/T innovation at the window's
    newest sample (`innovation` of __call__) stands NEWEST_ONSET_MIN out of its noise
    while the window's oldest sample already holds a contact: the F/T reading holds a
    force the moment it begins, the DOB's estimate one sample later and a tenth of it.
    It reads any jump of the external wrench as a new contact, a jump of a known
    contact's force too (for the few samples the DOB needs to catch up); the clean and
    perturbed worlds here have none (docs/eval/settings.md#newest-sample-onsets).
    keep_confident_duals: True (default): a dual estimate the classifier is sure of
    (p_dual >= CONFIDENT_DUAL_P) in a window whose base force is steady
    (`steady_force`) is not checked as single (`dual_residual_min`): that check is for
    the classifier's reading of a force that changes within the window as a second
    onset, and two steady contacts whose wrench one contact nearly explains are still
    two. Without `window` every dual estimate is checked.
    """

    def __init__(self, checker: QPChecker | None = None, refiner: SurfaceRefiner | None = None,
                 m: int = DEFAULT_REFINED, m_anchored: int = DEFAULT_REFINED_ANCHORED,
                 single_residual_max: float | None = SINGLE_RESIDUAL_MAX,
                 m_single: int = DEFAULT_REFINED_SINGLE,
                 noise: SensorNoise = DEFAULT_NOISE,
                 force_prior_n_per_s: float | None = FORCE_PRIOR_N_PER_S,
                 search_points: int = SEARCH_POINTS, cone_select: bool = True,
                 dual_residual_min: float | None = DUAL_RESIDUAL_MIN,
                 window_anchor: bool = True, switch_cost: float = SWITCH_COST,
                 dual_gain: float | None = DUAL_GAIN, pair_search: int = PAIR_SEARCH,
                 pair_search_points: int = PAIR_SEARCH_POINTS,
                 pushing_first: bool = True, single_search: bool = True,
                 keep_confident_duals: bool = True, line_search: bool = True,
                 edge_normals: bool = True, check_line_entries: bool = True,
                 tracked_dual_gain: float | None = TRACKED_DUAL_GAIN,
                 onset_gain: float | None = ONSET_GAIN,
                 spread_cloud: bool = True, fixed_point_check: bool = True,
                 two_instants: bool = True, newest_onset: bool = True) -> None:
        if force_prior_n_per_s is not None and not force_prior_n_per_s > 0:
            raise ValueError(f"force_prior_n_per_s must be positive, got {force_prior_n_per_s}")
        self.force_prior_n_per_s = force_prior_n_per_s
        self.cone_select = cone_select
        self.dual_residual_min = dual_residual_min
        self.window_anchor = window_anchor
        self.switch_cost = switch_cost
        self.dual_gain = dual_gain
        self.checker = checker or QPChecker()
        self.refiner = refiner or SurfaceRefiner(noise=noise)
        self.noise = noise
        self.weights = noise_weights(noise.sigma_wrench())
        self.m, self.m_single = m, m_single
        self.second = SecondContactSearch(self.refiner, m_anchored, search_points, pair_search,
                                          pair_search_points, pushing_first,
                                          self.checker.mu, self.checker.edges)
        self.single_residual_max = single_residual_max
        self.single_search = single_search
        self.keep_confident_duals = keep_confident_duals
        self.line_search = line_search
        self.edge_normals = edge_normals
        self.check_line_entries = check_line_entries
        self.tracked_dual_gain = tracked_dual_gain
        self.onset_gain = onset_gain
        self.spread_cloud = spread_cloud
        self.fixed_point_check = fixed_point_check
        self.two_instants = two_instants
        self.onset_statistic = OnsetStatistic(noise.sigma_wrench()) if newest_onset else None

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

    def __call__(self, est: ContactEstimate, q: np.ndarray, w_hat: np.ndarray,
                 anchor: Anchor | None = None,
                 pair: tuple[Anchor, Anchor] | None = None,
                 deadline_s: float | None = None,
                 window: np.ndarray | None = None,
                 window_q_first: np.ndarray | None = None,
                 innovation: np.ndarray | None = None) -> RefinedEstimate:
        """Refine `est` (at joint angles q (7,) rad, DOB wrench w_hat (13,)).

        anchor: a contact known from history (the latest refined single contact). With
        it, a single estimate refines the anchor as one more candidate (the contact is
        tracked: a window whose samples all miss its basin keeps the remembered point,
        if it still explains the wrench best), and a dual estimate pairs the anchor
        (prior ANCHOR_PRIOR_M) with the samples that best explain the wrench beside it,
        instead of pairing the two k-means clusters.
        pair: the best refined pair of the latest dual estimate; a dual estimate refines
        it as one more candidate (both contacts tracked).
        With `single_residual_max` set, a single estimate whose best refined residual is
        above it is refined again as a dual one (the returned n_contacts says which).
        deadline_s: a `time.perf_counter()` instant after which no refinement iteration
        starts (`SurfaceRefiner.refine`), nor the pair search or the window's anchor;
        the result says whether it cut any iteration (`degraded`).
        window: the window's DOB estimates (T, 13), oldest first; without an anchor, a
        dual estimate takes contact 1 from its oldest sample when one contact explains
        it (`window_anchor`). window_q_first: (7,) rad, the joint angles at the window's
        oldest sample (`fixed_point_check`; None: q). innovation: (6,) [N, N m] the base
        F/T innovation at the window's newest sample (`newest_onset`; None: not known).
        """
        t0 = time.perf_counter()
        history = anchor is not None or pair is not None
        contacts = self._project(est, q)
        kin = self.checker.kin
        kin.update(q)
        w_hat = np.asarray(w_hat, dtype=float)
        verdict = self._count(kin, q, w_hat, est, contacts, anchor, pair, window,
                              deadline_s, window_q_first)
        # a single count, or a dual one only tried (kept if the pair explains it better)
        if (verdict.n_contacts == 1 or verdict.trial_gain is not None) \
                and self._newest_onset(q, window, innovation):
            verdict = replace(verdict, n_contacts=2, trial_gain=None)
        n_c, anchor = verdict.n_contacts, verdict.anchor
        if n_c == 1:
            out, cand, _ = verdict.single
        else:
            if anchor is None:
                anchor = self._window_anchor(kin, q, window, contacts, deadline_s)
            cand = self._dual_candidates(kin, w_hat, est, contacts, anchor, deadline_s)
            if pair is not None:
                cand = self._with_tracked(cand, list(pair), kin)
            out, cand, dual_objective = self._refine(kin, w_hat, cand, deadline_s)
            if verdict.trial_gain is not None \
                    and not dual_objective[0] < verdict.trial_gain * verdict.single[2][0]:
                (out, cand, _), n_c = verdict.single, 1  # two contacts not far better
        best = 0  # candidates come best first
        qp = self.checker.solve(q, w_hat, out.points_base[best], out.link_ids[best],
                                out.normals_base[best], self.weights)
        points = out.points_base.reshape(-1, 3)
        if n_c == 2 and self.spread_cloud:
            cloud = self._dual_cloud(kin, q, w_hat, contacts, out, history, window,
                                     window_q_first, deadline_s)
        else:
            cloud = _merged_cloud(contacts.points, cand.pick, points)
        return RefinedEstimate(points, n_c, out.points_base[best], out.residual,
                               out.forces_base, qp, (time.perf_counter() - t0) * 1e3,
                               cand.pick, out.link_ids[best], out.forces_base[best],
                               self._force_std(kin, w_hat, out, best), cloud,
                               out.iterations < self.refiner.iterations)

    def _dual_cloud(self, kin: Kinematics, q: np.ndarray, w_hat: np.ndarray,
                    contacts: SurfaceContacts, out: Refined, history: bool,
                    window: np.ndarray | None, q_first: np.ndarray | None,
                    deadline_s: float | None) -> np.ndarray:
        """A dual estimate's published cloud: that of its pairs refined against two
        instants (`_two_instant_cloud`), or else the spread cover of its refined pairs."""
        cloud = None
        if self.two_instants and not history and window is not None \
                and q_first is not None and not past(deadline_s):
            cloud = self._two_instant_cloud(kin, q, w_hat, contacts, out,
                                            np.asarray(window, float)[0],
                                            np.asarray(q_first, float), deadline_s)
        if cloud is None:
            cloud = _spread_cloud(contacts.points, out.points_base, out.residual)
        return cloud

    def _two_instant_cloud(self, kin: Kinematics, q: np.ndarray, w_hat: np.ndarray,
                           contacts: SurfaceContacts, out: Refined, w_old: np.ndarray,
                           q_old: np.ndarray, deadline_s: float | None
                           ) -> np.ndarray | None:
        """The pairs `out` refined against the window's oldest sample w_old (at q_old)
        and its newest: the best pair of the newest sample (the markers'), the best of
        both instants, then the spread cover within TWO_INSTANT_GAP; None where the
        window changes by TWO_INSTANT_CHANGE_MAX or more or no pair fits both within
        TWO_INSTANT_FIT_MAX."""
        if not np.linalg.norm((w_hat - w_old) / self.refiner.sigma) < TWO_INSTANT_CHANGE_MAX:
            return None
        fit = refine_two_instants(self.refiner, kin, w_old, q_old, w_hat, q, out.link_ids,
                                  out.points_base, out.normals_base, deadline_s=deadline_s)
        if not fit.cost.min() <= TWO_INSTANT_FIT_MAX:  # the forces turned: no such pair
            return None
        order = np.argsort(fit.cost, kind="stable")
        cost = fit.cost[order]
        return _spread_cloud(contacts.points,
                             np.concatenate([out.points_base[:1], fit.points_base[order]]),
                             np.sqrt(np.concatenate([cost[:1], cost])), TWO_INSTANT_GAP,
                             leading=2)

    def _count(self, kin: Kinematics, q: np.ndarray, w_hat: np.ndarray,
               est: ContactEstimate, contacts: SurfaceContacts, anchor: Anchor | None,
               pair: tuple[Anchor, Anchor] | None, window: np.ndarray | None,
               deadline_s: float | None, window_q_first: np.ndarray | None = None
               ) -> _Verdict:
        """How many contacts to refine, from the classifier's count and what one contact
        leaves of the wrench (the single-contact refinement, when the count is 1 or a
        dual estimate is checked), rule by rule:

        - dual, checked (`dual_residual_min`; not a confident dual in a steady window,
          `keep_confident_duals`): single when one contact leaves less than
          dual_residual_min (and, with `fixed_point_check`, explains the window's
          oldest sample too), and then tried as dual (`onset_gain`) when its force jumped
          from the anchor's, or, without an anchor, when the window shows a second
          onset (`_onset_anchor`);
        - single above `single_residual_max`: the surface search's single contact
          (`single_search`) when it explains the wrench, else dual;
        - single with an anchor, objective above DUAL_CHECK_ABOVE: tried as dual
          (`dual_gain`, `tracked_dual_gain` with a tracked pair);
        - single without an anchor: tried as dual when the window shows a second onset.
        A dual "tried" is kept only if its objective is below trial_gain times the
        single's."""
        n_c = est.n_contacts
        check_single = n_c == 2 and self.dual_residual_min is not None and not (
            self.keep_confident_duals and est.p_dual >= CONFIDENT_DUAL_P
            and window is not None and steady_force(np.asarray(window, float)))
        if n_c == 2 and not check_single:
            return _Verdict(2, None, anchor, None)
        cand = self._single_candidates(q, w_hat, contacts,
                                       CHECK_SINGLE_CANDIDATES if check_single else None)
        if self.line_search and (not check_single or (
                self.check_line_entries and anchor is None and pair is None)):
            cand = self._with_line_entries(cand, kin, w_hat)
        if anchor is not None:
            cand = self._with_tracked(cand, [anchor], kin)
        single = self._refine(kin, w_hat, cand, deadline_s)
        out, _, objective = single
        residual = out.residual[0]
        if check_single:
            if not residual < self.dual_residual_min:
                return _Verdict(2, None, anchor, single)
            if self.fixed_point_check and window is not None \
                    and est.p_dual >= CONFIDENT_DUAL_P and not \
                    self._fixed_point_explains(kin, q, w_hat, np.asarray(window, float),
                                               out, window_q_first):
                return _Verdict(2, None, anchor, single)
            if anchor is None:
                return self._onset_verdict(kin, q, window, contacts, deadline_s, single)
            if self.onset_gain is not None and not past(deadline_s) \
                    and self._jumped(kin, anchor, w_hat, out):
                return _Verdict(2, self.onset_gain, anchor, single)
            return _Verdict(1, None, anchor, single)
        if self.single_residual_max is not None and residual > self.single_residual_max:
            found = self._searched_single(kin, w_hat, contacts, deadline_s)
            if found is None:
                return _Verdict(2, None, anchor, single)
            return _Verdict(1, None, anchor, found)
        if self.dual_gain is not None and anchor is not None \
                and objective[0] > DUAL_CHECK_ABOVE and not past(deadline_s):
            gain = self.dual_gain if pair is None or self.tracked_dual_gain is None \
                else self.tracked_dual_gain
            return _Verdict(2, gain, anchor, single)
        if anchor is None:
            return self._onset_verdict(kin, q, window, contacts, deadline_s, single)
        return _Verdict(1, None, anchor, single)

    def _newest_onset(self, q: np.ndarray, window: np.ndarray | None,
                      innovation: np.ndarray | None) -> bool:
        """Whether a contact began at the window's newest sample (`newest_onset`): its
        base F/T innovation is NEWEST_ONSET_MIN out of its noise and the window's oldest
        sample already holds a contact (WINDOW_ANCHOR_NULL; else it is the first)."""
        if self.onset_statistic is None or innovation is None or window is None:
            return False
        oldest = np.asarray(window, dtype=float)[0]
        if not np.linalg.norm(oldest / self.refiner.sigma) > WINDOW_ANCHOR_NULL:
            return False
        return self.onset_statistic(q, innovation) >= NEWEST_ONSET_MIN

    def _fixed_point_explains(self, kin: Kinematics, q: np.ndarray, w_hat: np.ndarray,
                              window: np.ndarray, out: Refined,
                              q_first: np.ndarray | None) -> bool:
        """Whether one contact at one point of its link explains both the window's newest
        sample (w_hat, at q) and its oldest (at q_first), with a force of its own at
        each: the sum of both squared residuals below FIXED_POINT_MAX for one of the
        refined single candidates `out` or the entries of w_hat's line of action (where
        the true point of a contact whose force changed may lie when CDM's samples
        missed it). window: (T, 13) DOB estimates, oldest first; q_first: (7,) rad (None:
        q, the window's motion left out; tens of ms of motion then leave even the true
        point's residual at the oldest sample high where the force is large). kin is
        left at q."""
        links_e, points_e, _ = self._line_entries(kin, w_hat)
        links = np.concatenate([out.link_ids[:, 0], links_e])
        points = np.concatenate([out.points_base[:, 0], points_e])
        _, _, newest = self.refiner.solve_forces(kin, w_hat, links[:, None], points[:, None])
        if q_first is None:
            _, _, oldest = self.refiner.solve_forces(kin, window[0], links[:, None],
                                                     points[:, None])
        else:
            local = to_link(links, points, *kin.link_poses())
            with kin.at(np.asarray(q_first, float)):
                points = to_base(links, local, *kin.link_poses())
                _, _, oldest = self.refiner.solve_forces(kin, window[0], links[:, None],
                                                         points[:, None])
        total = (oldest**2).sum(1) + (newest**2).sum(1)
        return bool(total.min() < FIXED_POINT_MAX)

    def _onset_verdict(self, kin: Kinematics, q: np.ndarray, window: np.ndarray | None,
                       contacts: SurfaceContacts, deadline_s: float | None,
                       single: tuple[Refined, _Candidates, np.ndarray]) -> _Verdict:
        """Without history, one contact: tried as dual (`onset_gain`) from the window's
        anchor when a second contact began inside the window, else single."""
        anchor = self._onset_anchor(kin, q, window, contacts, deadline_s)
        if anchor is None:
            return _Verdict(1, None, None, single)
        return _Verdict(2, self.onset_gain, anchor, single)

    def _window_anchor(self, kin: Kinematics, q: np.ndarray, window: np.ndarray | None,
                       contacts: SurfaceContacts, deadline_s: float | None
                       ) -> Anchor | None:
        """Contact 1 from the window's settled oldest samples when a second contact
        began inside it (`_anchor_from_window`); None when `window_anchor` is off,
        without a window, or past the deadline."""
        if not self.window_anchor or window is None or past(deadline_s):
            return None
        return self._anchor_from_window(kin, q, np.asarray(window, float), contacts)

    def _onset_anchor(self, kin: Kinematics, q: np.ndarray, window: np.ndarray | None,
                      contacts: SurfaceContacts, deadline_s: float | None
                      ) -> Anchor | None:
        """`onset_gain` without history: the `_window_anchor`, None when it is off."""
        if self.onset_gain is None:
            return None
        return self._window_anchor(kin, q, window, contacts, deadline_s)

    def _jumped(self, kin: Kinematics, anchor: Anchor, w_hat: np.ndarray, out: Refined
                ) -> bool:
        """Whether the best refined single candidate's force jumped from the anchor's
        (`force_jump`, at the force prior's rate)."""
        std = self._force_std(kin, w_hat, out, 0)
        new = Anchor.from_base(kin, int(out.link_ids[0, 0]), out.points_base[0, 0],
                               out.forces_base[0, 0], float(std[0]))
        return force_jump(anchor, new, self.force_prior_n_per_s)

    def _searched_single(self, kin: Kinematics, w_hat: np.ndarray,
                         contacts: SurfaceContacts, deadline_s: float | None
                         ) -> tuple[Refined, _Candidates, np.ndarray] | None:
        """`single_search`: the refined single candidates from the surface points that
        explain w_hat best alone, when the best of them leaves less than
        `dual_residual_min` (else, or when off or past the deadline, None)."""
        threshold = self.dual_residual_min
        if not self.single_search or threshold is None or past(deadline_s):
            return None
        pool = self.second.pool(kin, contacts)
        links, points = pool.links[:, None], pool.points[:, None]
        _, _, resid = self.refiner.solve_forces(kin, w_hat, links, points)
        top = np.argsort((resid**2).sum(1), kind="stable")[:SINGLE_SEARCH_STARTS]
        cand = _Candidates(pool.pick[top][:, None], links[top], points[top],
                           pool.normals[top][:, None], None)
        out, cand, objective = self._refine(kin, w_hat, cand, deadline_s)
        return (out, cand, objective) if out.residual[0] < threshold else None

    def _anchor_from_window(self, kin: Kinematics, q: np.ndarray, window: np.ndarray,
                            contacts: SurfaceContacts) -> Anchor | None:
        """Contact 1 from the window's oldest sample, when one contact explains it: in a
        window in which a second contact begins, the samples before its onset see the
        first alone. Its point and force then anchor the pair as history would (age:
        the window's length). window: (T, 13) DOB estimates, oldest first.

        None unless the oldest sample is in contact (noise-weighted norm above
        WINDOW_ANCHOR_NULL), it has settled (`settled_onset`: not a DOB still rising to
        a contact that began just before; a second contact may begin within the
        window's first samples), the wrench then changes within the window by
        more than WINDOW_ANCHOR_NULL (an onset in it), and one contact explains the
        oldest sample. Its candidates: the CHECK_SINGLE_CANDIDATES samples that best
        explain that sample alone and, with `line_search`, the entries of its line of
        action (CDM drew the samples for the whole window, often none near contact 1)."""
        sigma = self.refiner.sigma
        w_first = window[0]
        if np.linalg.norm(w_first / sigma) < WINDOW_ANCHOR_NULL \
                or not settled_onset(window, sigma) \
                or np.linalg.norm((window[-1] - w_first) / sigma) < WINDOW_ANCHOR_NULL:
            return None
        cand = self._single_candidates(q, w_first, contacts, CHECK_SINGLE_CANDIDATES)
        if self.line_search:  # the samples are the whole window's: often none near it
            cand = self._with_line_entries(cand, kin, w_first)
        out, _, _ = self._refine(kin, w_first, cand)
        if out.residual[0] > SINGLE_RESIDUAL_MAX:
            return None
        std = self._force_std(kin, w_first, out, 0)
        anchor = Anchor.from_base(kin, int(out.link_ids[0, 0]), out.points_base[0, 0],
                                  out.forces_base[0, 0], float(std[0]))
        return anchor.aged((WINDOW_STEPS - 1) * SIM_DT)

    def _force_std(self, kin: Kinematics, w_hat: np.ndarray, out: Refined, best: int
                   ) -> np.ndarray:
        """(n_c,) N: per-component std of the best candidate's LS forces from the noise
        alone, sqrt(mean diag) of each contact's block of (A^T Sigma^-1 A)^-1."""
        a_w, _, _ = self.refiner.solve_forces(kin, w_hat, out.link_ids[best][None],
                                              out.points_base[best][None])
        cov = np.linalg.pinv(a_w[0].T @ a_w[0])
        n_c = out.link_ids.shape[1]
        return np.sqrt([np.trace(cov[3 * c:3 * c + 3, 3 * c:3 * c + 3]) / 3
                        for c in range(n_c)])

    def _anchor_prior(self, tracked: list[Anchor]) -> tuple[np.ndarray, np.ndarray]:
        """Prior mean (n_c, 3) N and inverse variance (n_c,) of remembered contacts
        (0 where a contact has no force or the prior is off)."""
        mean, inv_var = np.zeros((len(tracked), 3)), np.zeros(len(tracked))
        if self.force_prior_n_per_s is None:
            return mean, inv_var
        for c, a in enumerate(tracked):
            if a.force_base is not None:
                mean[c] = a.force_base
                inv_var[c] = 1.0 / a.force_std_n(self.force_prior_n_per_s) ** 2
        return mean, inv_var

    def _refine(self, kin: Kinematics, w_hat: np.ndarray, cand: _Candidates,
                deadline_s: float | None = None
                ) -> tuple[Refined, _Candidates, np.ndarray]:
        """The refined candidates, best first (data and priors together, as refined),
        the candidates' picks in that order, and their objectives (m,) (ascending)."""
        out = self.refiner.refine(kin, w_hat, cand.links, cand.points, cand.prior_m,
                                  normals_base=cand.normals, deadline_s=deadline_s,
                                  force_prior=cand.force_prior)
        extra = np.zeros(len(out.residual))
        if cand.prior_m is not None:
            extra = (out.travel_m**2 / cand.prior_m**2).sum(1)
        # Single contacts only: a pair tracked from a transition window can be wrong in
        # its small second contact, and holding it cost more than it saved (SWITCH_COST).
        if cand.tracked and self.switch_cost and cand.links.shape[1] == 1:
            extra = extra + self.switch_cost * away_from_last(out.points_base)
        objective = out.residual**2 + extra  # unconstrained forces: the cone's lower bound
        if out.force_prior_cost is not None:
            objective = objective + out.force_prior_cost
        if self.cone_select:
            objective = self._cone_objective(kin, w_hat, out, cand.force_prior, extra,
                                             objective, deadline_s)
        order = np.argsort(objective, kind="stable")
        out = Refined(out.points_base[order], out.link_ids[order], out.normals_base[order],
                      out.forces_base[order], out.residual[order], out.travel_m[order],
                      None if out.force_prior_cost is None else out.force_prior_cost[order],
                      out.iterations)
        cand = replace(cand, pick=cand.pick[order])
        return out, cand, objective[order]

    def _cone_objective(self, kin: Kinematics, w_hat: np.ndarray, out: Refined,
                        force_prior: ForcePrior | None, extra: np.ndarray, ls: np.ndarray,
                        deadline_s: float | None = None) -> np.ndarray:
        """(m,) each refined candidate's friction-cone QP objective (forces that push,
        inside the cone: a pair that explains the wrench only by pulling scores high),
        plus the force prior at the QP's forces and `extra` (m,) (the point priors);
        ls (m,): the same objective with the least-squares forces (a lower bound).

        Exact where it matters, cheap elsewhere: a candidate whose least-squares forces
        are inside the cones has that objective already (the QP's optimum), and one
        whose least-squares objective (a lower bound) is above the best found so far
        cannot win and keeps it (inf for the QP is not needed to rank it last). After
        `deadline_s` no QP starts: the candidates left unchecked rank after the checked
        ones (by their lower bound when none was checked)."""
        q = kin.q
        if out.link_ids.shape[1] == 1:  # exact and vectorised for single contacts
            contacts = SurfaceContacts(out.points_base[:, 0], out.link_ids[:, 0],
                                       out.normals_base[:, 0], np.zeros(len(out.residual)))
            scores = self.checker.score_single(q, w_hat, contacts, self.weights)
            objective = scores.objective + extra
            if force_prior is not None:
                objective = objective + force_prior.cost(scores.forces[:, None])
            if self.edge_normals:
                self._edge_normals(kin, w_hat, out, force_prior, extra, ls, objective)
            return objective
        inside = self._inside_cones(out)
        if self.edge_normals and not inside.all():
            may_win = ~inside & (ls < np.where(inside, ls, np.inf).min())
            if may_win.any():
                self._aligned_normals(kin, out, np.flatnonzero(may_win))
                inside = self._inside_cones(out)
        objective = np.where(inside, ls, np.inf)
        best = objective.min()
        for i in np.argsort(ls):
            if inside[i]:
                continue
            if ls[i] >= best:
                objective[i] = ls[i]  # a lower bound above the best: it cannot win
                continue
            if past(deadline_s):
                continue  # not checked in time: ranked after every checked one (inf)
            qp = self.checker.solve(q, w_hat, out.points_base[i], out.link_ids[i],
                                    out.normals_base[i], self.weights)
            objective[i] = qp.objective + extra[i]
            if force_prior is not None:
                objective[i] += force_prior.cost(qp.forces[None])[0]
            best = min(best, objective[i])
        if not np.isfinite(objective).any():  # nothing checked in time: the bounds
            return ls
        return objective

    def _inside_cones(self, out: Refined) -> np.ndarray:
        """(m,) whether every contact's least-squares force of each candidate lies in
        its friction pyramid."""
        m, n_c = out.link_ids.shape
        facets = pyramid(-out.normals_base.reshape(-1, 3), self.checker.mu,
                         self.checker.edges)[1].reshape(m, n_c, -1, 3)
        return (np.einsum("mcjk,mck->mcj", facets, out.forces_base) >= 0).all(axis=(1, 2))

    def _aligned_normals(self, kin: Kinematics, out: Refined, rows: np.ndarray) -> None:
        """`edge_normals` for pairs: each contact of candidates `rows` takes, of the
        normals of the faces around its point (`RobotSurface.nearby_normals_base`), the
        one its least-squares force pushes most squarely into (out.normals_base updated
        in place; one QP per pair instead of one per combination of normals)."""
        pos, rot = kin.link_poses()
        links = out.link_ids[rows].reshape(-1)
        points = out.points_base[rows].reshape(-1, 3)
        forces = out.forces_base[rows].reshape(-1, 3)
        normals = self.refiner.surface.nearby_normals_base(links, points, pos, rot,
                                                           EDGE_FACES, EDGE_RADIUS_M)
        push = -np.einsum("nkj,nj->nk", normals, forces)  # |F| cos(angle to -normal)
        best = normals[np.arange(len(points)), np.argmax(push, axis=1)]
        out.normals_base[rows] = best.reshape(len(rows), -1, 3)

    def _edge_normals(self, kin: Kinematics, w_hat: np.ndarray, out: Refined,
                      force_prior: ForcePrior | None, extra: np.ndarray, ls: np.ndarray,
                      objective: np.ndarray) -> None:
        """Single candidates whose force the cone cut and that could still win (their
        least-squares objective ls below the best): the cone QP again with the normals
        of the faces around the point (`RobotSurface.nearby_normals_base`), keeping the
        lowest; objective (m,) and out.normals_base updated in place."""
        cut = (objective > ls + 1e-9) & (ls < objective.min())
        rows = np.flatnonzero(cut)
        if len(rows) == 0:
            return
        pos, rot = kin.link_poses()
        links, points = out.link_ids[rows, 0], out.points_base[rows, 0]
        normals = self.refiner.surface.nearby_normals_base(links, points, pos, rot,
                                                           EDGE_FACES, EDGE_RADIUS_M)
        k = normals.shape[1]
        contacts = SurfaceContacts(np.repeat(points, k, 0), np.repeat(links, k),
                                   normals.reshape(-1, 3), np.zeros(len(rows) * k))
        scores = self.checker.score_single(kin.q, w_hat, contacts, self.weights)
        alt = scores.objective.reshape(len(rows), k) + extra[rows, None]
        if force_prior is not None:
            prior = ForcePrior(np.repeat(force_prior.mean_n[rows], k, 0),
                               np.repeat(force_prior.inv_var[rows], k, 0))
            alt = alt + prior.cost(scores.forces[:, None]).reshape(len(rows), k)
        best = np.argmin(alt, axis=1)
        lowest = alt.min(axis=1)
        better = lowest < objective[rows]
        objective[rows[better]] = lowest[better]
        out.normals_base[rows[better], 0] = normals[better, best[better]]

    def _single_candidates(self, q: np.ndarray, w_hat: np.ndarray,
                           contacts: SurfaceContacts, m: int | None = None) -> _Candidates:
        """The m (default m_single) samples with the lowest friction-cone QP objective,
        each alone (every sample, unscored, when m covers them all)."""
        m = self.m_single if m is None else m
        if m >= len(contacts.points):
            pick = np.arange(len(contacts.points))[:, None]
        else:
            scores = self.checker.score_single(q, w_hat, contacts, self.weights)
            pick = np.argsort(scores.objective)[:m, None]  # (m, 1)
        return _Candidates(pick, contacts.links[pick], contacts.points[pick],
                           contacts.normals[pick], None)

    def _line_entries(self, kin: Kinematics, wrench: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where the line of action of `wrench` (13,)'s base part enters the touchable
        surface with its force pushing (`line_of_action`), at kin's q: links (K,),
        points (K, 3), outward normals (K, 3), base_link; none under MIN_FORCE_N."""
        line = base_line(wrench)
        if line is None:
            return np.zeros(0, dtype=int), np.zeros((0, 3)), np.zeros((0, 3))
        pos, rot = kin.link_poses()
        return pushing_entries(self.refiner.surface, pos, rot, *line)

    def _with_line_entries(self, cand: _Candidates, kin: Kinematics, w_hat: np.ndarray
                           ) -> _Candidates:
        """Single-contact candidates and, after them, the entries of w_hat's line of
        action (pick LINE_PICK): every one of them explains the base wrench, and CDM's
        samples may cover only one."""
        links, points, normals = self._line_entries(kin, w_hat)
        if len(links) == 0:
            return cand
        return _Candidates(np.vstack([cand.pick, np.full((len(links), 1), LINE_PICK)]),
                           np.vstack([cand.links, links[:, None]]),
                           np.concatenate([cand.points, points[:, None]]),
                           np.concatenate([cand.normals, normals[:, None]]), cand.prior_m)

    def _pool_with_line(self, pool: Pool, kin: Kinematics, w_rest: np.ndarray) -> Pool:
        """The pool and the line-of-action entries (pick LINE_PICK) of w_rest (13,), the
        wrench left to the second contact once the anchor's remembered force is out."""
        links, points, normals = self._line_entries(kin, w_rest)
        return Pool(np.concatenate([pool.pick, np.full(len(links), LINE_PICK)]),
                    np.concatenate([pool.links, links]),
                    np.concatenate([pool.points, points]),
                    np.concatenate([pool.normals, normals]))

    def _dual_candidates(self, kin: Kinematics, w_hat: np.ndarray, est: ContactEstimate,
                         contacts: SurfaceContacts, anchor: Anchor | None,
                         deadline_s: float | None = None) -> _Candidates:
        """Pairs: without an anchor, the m that the pair search finds (`pair_search`;
        else, or past the deadline, the i-th sample of one k-means cluster with the i-th
        of the other, ordered by distance to their centres: as many as the smaller
        cluster holds), refined without a point prior; with an anchor, the anchor with
        each of the samples or search points that best complete it."""
        if anchor is None:
            if self.second.pair_search and not past(deadline_s):
                pool, rows = self.second.search_pairs(kin, w_hat, contacts, self.m,
                                                      deadline_s)
                return _Candidates(pool.pick[rows], pool.links[rows], pool.points[rows],
                                   pool.normals[rows], None)
            pick = kmeans_pairs(est, self.m)
            return _Candidates(pick, contacts.links[pick], contacts.points[pick],
                               contacts.normals[pick], None)
        point_a, normal_a = anchor.on_surface(kin, self.refiner)
        mean, inv_var = self._anchor_prior([anchor, NO_FORCE])
        pool = self.second.pool(kin, contacts)
        if self.line_search and anchor.force_base is not None:
            pool = self._pool_with_line(pool, kin, w_hat - wrench_matrices(
                kin, np.array([anchor.link]), point_a[None])[0] @ anchor.force_base)
        second = self.second.complete(kin, w_hat, anchor.link, point_a, pool, mean, inv_var)
        n = len(second)
        prior = None if not inv_var.any() else ForcePrior(
            np.broadcast_to(mean, (n, 2, 3)).copy(), np.broadcast_to(inv_var, (n, 2)).copy())
        return _Candidates(
            np.stack([np.full(n, -1), pool.pick[second]], axis=1),  # -1: the anchor
            np.stack([np.full(n, anchor.link), pool.links[second]], axis=1),
            np.stack([np.broadcast_to(point_a, (n, 3)), pool.points[second]], axis=1),
            np.stack([np.broadcast_to(normal_a, (n, 3)), pool.normals[second]], axis=1),
            np.array([ANCHOR_PRIOR_M, ANCHORED_SECOND_PRIOR_M]), prior)

    def _with_tracked(self, cand: _Candidates, tracked: list[Anchor], kin: Kinematics
                      ) -> _Candidates:
        """Candidates (m, n_c) and one more from history: the n_c remembered contacts,
        put on their links' surfaces at kin's q (pick -1), with their forces' prior."""
        on_surface = [a.on_surface(kin, self.refiner) for a in tracked]
        points = np.stack([p for p, _ in on_surface])[None]  # (1, n_c, 3) base_link
        normals = np.stack([n for _, n in on_surface])[None]
        mean, inv_var = self._anchor_prior(tracked)
        prior = cand.force_prior
        if prior is not None or inv_var.any():
            m, n_c = cand.links.shape
            old = prior or ForcePrior(np.zeros((m, n_c, 3)), np.zeros((m, n_c)))
            prior = ForcePrior(np.concatenate([old.mean_n, mean[None]]),
                               np.concatenate([old.inv_var, inv_var[None]]))
        return _Candidates(np.vstack([cand.pick, np.full((1, len(tracked)), -1)]),
                           np.vstack([cand.links, [[a.link for a in tracked]]]),
                           np.concatenate([cand.points, points]),
                           np.concatenate([cand.normals, normals]), cand.prior_m, prior,
                           tracked=True)
