"""Refinement of CDM samples by physics (cdm_ros/inference/refinement.py)."""

from __future__ import annotations

import numpy as np
import pytest
from test_two_instants import _two_instant_case

from cdm_ros.constants import FRICTION_MU, WINDOW_STEPS
from cdm_ros.dataset.validate import observer_noise_sigma
from cdm_ros.estimation.dob import step_share
from cdm_ros.inference.engine import ContactEstimate
from cdm_ros.inference.refinement import (
    CLOUD_DUPLICATE_M,
    LINE_PICK,
    SPREAD_RESIDUAL_GAP,
    TWO_INSTANT_CHANGE_MAX,
    Refinement,
    _merged_cloud,
    _spread_cloud,
    count_check_settings,
    settled_onset,
)
from cdm_ros.inference.surface_refiner import SurfaceRefiner
from cdm_ros.inference.tracked import Anchor, away_from_last
from cdm_ros.robot.contact_wrench import contact_wrench
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import robot_surface, to_base, to_link
from cdm_ros.sensor_noise import DEFAULT_NOISE
from cdm_ros.sim.scenario import ScenarioSampler


def _dual_case(min_gap: int, seed: int, max_gap: int = 7):
    """Two contacts min_gap to max_gap links apart, where the shell is smooth around both
    (at Kinova's sharp edges and rims the refinement can stall: `RobotSurface.is_smooth`)."""
    sampler, surface = ScenarioSampler(), robot_surface()
    rng = np.random.default_rng(seed)
    while True:
        sc = sampler.sample(rng)
        if len(sc.contacts) == 2 \
                and min_gap <= abs(sc.contacts[0].link - sc.contacts[1].link) <= max_gap \
                and all(surface.is_smooth(c.link, c.point_link[None])[0] for c in sc.contacts):
            return sc


def _surface_samples(kin: Kinematics, n: int, rng: np.random.Generator,
                     away_from: np.ndarray | None = None, gap_m: float = 0.10) -> np.ndarray:
    """n points (base_link) area-uniform on the robot's surface at kin's q; with
    away_from (k, 3), only points gap_m or farther from all of those (oversampled)."""
    pos, rot = kin.link_poses()
    s_links, s_local, _ = robot_surface().sample(n if away_from is None else 8 * n, rng)
    points = to_base(s_links, s_local, pos, rot)
    if away_from is not None:
        points = points[np.linalg.norm(points[:, None] - away_from[None], axis=2).min(1)
                        >= gap_m]
    return points[:n]


@pytest.mark.parametrize("seed", [3, 5, 8])
def test_anchored_dual_finds_the_second_contact_among_scattered_samples(seed):
    """Contact 1 known from history (the anchor, its point only); the samples are a blob
    around contact 1 and points scattered over the whole robot, a few of them within 2 cm
    of contact 2. The pair search ranks those few (or search points near them) first, and
    the refined pair whose forces push lands on the truth. (Seed 3 missed by 10 mm when
    the unconstrained residual ranked the pairs: a pulling pair explained it as well.)"""
    sc = _dual_case(4, seed=seed)
    kin, surface = Kinematics(), robot_surface()
    links, points, _, forces = sc.contacts_base(kin)
    pos, rot = kin.link_poses()
    w = contact_wrench(kin, links, points, forces)
    rng = np.random.default_rng(0)
    scattered = _surface_samples(kin, 40, rng)
    samples = np.concatenate([points[0] + rng.normal(0, 0.01, (20, 3)), scattered,
                              points[1] + rng.normal(0, 0.012, (4, 3))])
    est = ContactEstimate(samples, 2, 0.9, points.copy(), True, 0.0)
    anchor = Anchor.from_base(kin, int(links[0]), points[0])
    out = Refinement()(est, sc.q0, w, anchor)
    assert np.all(out.source_indices[:, 0] == -1)  # contact 1 of every pair is the anchor
    assert np.all(out.source_indices[:, 1] != -1)
    assert np.all(out.best_links == links)
    assert np.linalg.norm(out.centers_base - points, axis=1).max() < 2e-3
    # the published (spread) cloud keeps n_p points and holds the refined pair; the
    # cloud by rank holds it or a point that repeats it (within CLOUD_DUPLICATE_M)
    assert out.cloud_base.shape == samples.shape
    assert np.array_equal(out.cloud_base[:2], out.centers_base)
    cloud = out.merged_cloud(samples)
    assert cloud.shape == samples.shape
    gap = np.linalg.norm(cloud[:, None] - out.centers_base[None], axis=2).min(0)
    assert gap.max() < CLOUD_DUPLICATE_M
    # every published point on the robot's surface
    d, _, _ = surface.signed_distance_base(out.cloud_base, pos, rot)
    assert np.abs(d).min(axis=1).max() < 1e-9


def test_the_cloud_holds_every_pair_a_shared_start_refined_to_the_best_in_its_place():
    """Two pairs started from sample 0 (the pair search pairs a start with several
    partners): the best-ranked pair's point takes sample 0's place, the other's a free
    slot (the unrefined sample farthest from the refined points), not the reverse; every
    refined point is published and the nearest unrefined sample stays."""
    samples = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [0, 0, 5], [0, 0, 9]])
    src = np.array([[0, 1], [0, 2]])
    refined = np.array([[0.1, 0, 0], [1.1, 0, 0], [0.2, 0, 0], [2.1, 0, 0]])
    cloud = _merged_cloud(samples, src, refined)
    assert np.array_equal(cloud[:3], refined[[0, 1, 3]])
    assert np.array_equal(cloud[5], refined[2])  # sample 5 was the farthest
    assert np.array_equal(cloud[[3, 4]], samples[[3, 4]])


def test_a_refined_point_that_repeats_one_in_the_cloud_leaves_the_sample_it_would_replace():
    """Pairs of one family refined to the same points: a point from history (pick -1)
    within CLOUD_DUPLICATE_M of a published refined point takes no slot, one farther does."""
    samples = np.array([[0.0, 0, 0], [1, 0, 0], [0, 0, 5], [0, 0, 9]])
    src = np.array([[0, -1], [1, -1]])
    near = 0.5 * CLOUD_DUPLICATE_M
    refined = np.array([[0.1, 0, 0], [0.1 + near, 0, 0], [1.1, 0, 0], [2.0, 0, 0]])
    cloud = _merged_cloud(samples, src, refined)
    assert np.array_equal(cloud[:2], refined[[0, 2]])
    assert np.array_equal(cloud[3], refined[3])  # the farther one, in the farthest slot
    assert np.array_equal(cloud[2], samples[2])  # the repeat replaced nothing


def test_a_dual_cloud_covers_the_whole_family_of_pairs_that_explain_the_wrench():
    """96 pairs explain the wrench equally well (residual 1), the 60 best-ranked within
    1 cm of (0, 0, 0), the others along 10 cm of x, the true contact at one of them
    (x = 7.9 cm): the spread cloud publishes a point within 3 mm of it (the pairs are
    2.6 mm apart), the cloud by rank none within 5 cm (its slots go to the crowd)."""
    rng = np.random.default_rng(0)
    samples = rng.normal(0.0, 0.3, (64, 3))
    crowd = rng.uniform(-0.005, 0.005, (60, 2, 3))
    along = np.zeros((36, 2, 3))
    along[:, :, 0] = np.linspace(0.01, 0.10, 36)[:, None]
    along[:, 1, 1] = 0.5  # the other contact of each pair, elsewhere
    pairs = np.concatenate([crowd, along])
    truth = along[27, 0]
    residual = np.ones(len(pairs))
    spread = _spread_cloud(samples, pairs, residual)
    by_rank = _merged_cloud(samples, np.arange(192).reshape(96, 2) % 64,
                            pairs.reshape(-1, 3))
    assert spread.shape == samples.shape
    assert np.linalg.norm(spread - truth, axis=1).min() < 3e-3
    assert np.linalg.norm(by_rank - truth, axis=1).min() > 0.05


def test_the_dual_cloud_leaves_out_implausible_pairs_and_repeats_and_fills_with_far_samples():
    """The best pair's points come first; a pair whose squared residual exceeds the best's
    by more than SPREAD_RESIDUAL_GAP and a point within CLOUD_DUPLICATE_M of one taken are
    left out; the free slots go to the samples farthest from the refined points."""
    samples = np.array([[0.0, 0, 0], [0, 0, 1], [0, 0, 9], [0, 0, 5], [0, 0, 2]])
    near = 0.5 * CLOUD_DUPLICATE_M
    pairs = np.array([[[0.0, 0, 0.1], [0, 0, 0.2]],  # best
                      [[0.0, 0, 0.1 + near], [0, 0, 0.3]],  # a repeat, and a new point
                      [[5.0, 0, 0], [6, 0, 0]]])  # explains the wrench far worse
    best = 1.0
    residual = np.array([best, best, np.sqrt(best**2 + SPREAD_RESIDUAL_GAP + 0.1)])
    cloud = _spread_cloud(samples, pairs, residual)
    assert np.array_equal(cloud[:2], pairs[0])
    assert np.array_equal(cloud[2], pairs[1, 1])
    assert np.array_equal(cloud[3:], samples[[2, 3]])  # the farthest two, in sample order
    residual[2] = np.sqrt(best**2 + SPREAD_RESIDUAL_GAP - 0.1)
    assert (_spread_cloud(samples, pairs, residual)[:, 0] >= 5.0).sum() == 2
    # a best pair with no finite residual is still published, first
    residual[0] = np.nan
    assert np.array_equal(_spread_cloud(samples, pairs, residual)[:2], pairs[0])


def _single_case_with_samples_elsewhere(seed: int):
    """A single contact (noise-free wrench) and 64 samples on the surface, none within
    10 cm of it: no sample starts in the contact's basin."""
    sc = ScenarioSampler().sample(np.random.default_rng(seed))
    kin = Kinematics()
    links, points, normals, forces = sc.contacts_base(kin)
    far = _surface_samples(kin, 64, np.random.default_rng(seed), away_from=points[:1])
    est = ContactEstimate(far, 1, 0.1, far.mean(0, keepdims=True), False, 0.0)
    w = contact_wrench(kin, links[:1], points[:1], forces[:1])
    return sc, kin, links[0], points[0], normals[0], est, w


@pytest.mark.parametrize("seed", [3, 5, 8, 13])
def test_a_single_contact_every_sample_misses_is_found_by_the_surface_search(seed):
    """The samples are all 10 cm or more from the contact: refined, they explain the
    wrench so badly that the count check would call it dual; the surface search (its
    fixed search points) finds the one contact instead, within 0.5 mm. Without it (and
    without the line of action's entries, which would find it too), two contacts: the
    wrong count (the pair search may put one of them on the contact)."""
    sc, _, link, point, _, est, w = _single_case_with_samples_elsewhere(seed)
    searched = Refinement(line_search=False)(est, sc.q0, w)
    assert searched.n_contacts == 1 and searched.best_links[0] == link
    assert np.linalg.norm(searched.centers_base[0] - point) < 5e-4
    assert searched.cloud_base.shape == est.samples_base.shape
    assert searched.source_indices[0, 0] == -2  # it started from a search point
    unsearched = Refinement(single_search=False, line_search=False)(est, sc.q0, w)
    assert unsearched.n_contacts == 2


@pytest.mark.parametrize("seed", [3, 5, 8, 13])
def test_a_single_contact_every_sample_misses_is_found_on_the_line_of_action(seed):
    """The same samples, all 10 cm or more from the contact, and no surface search: the
    base wrench's line of action enters the surface at the contact, and that entry,
    refined, is the estimate (single, within 0.5 mm), published in the cloud."""
    sc, _, link, point, _, est, w = _single_case_with_samples_elsewhere(seed)
    out = Refinement(single_search=False)(est, sc.q0, w)
    assert out.n_contacts == 1 and out.best_links[0] == link
    assert np.linalg.norm(out.centers_base[0] - point) < 5e-4
    assert out.source_indices[0, 0] == LINE_PICK
    assert np.linalg.norm(out.cloud_base - point, axis=1).min() < 5e-4


@pytest.mark.parametrize("seed", [3, 5, 8, 13])
def test_a_dual_estimate_of_one_contact_every_sample_misses_is_single_by_its_line_entry(seed):
    """The classifier, unsure (p_dual 0.8), reads one contact as two and its samples all
    miss the contact by 10 cm or more: the samples that check the dual estimate as one
    contact refine to no single point that explains the wrench, but the line of
    action's entry does (`check_line_entries`): published as one contact, on it."""
    sc, _, link, point, _, single, w = _single_case_with_samples_elsewhere(seed)
    est = ContactEstimate(single.samples_base, 2, 0.8, single.samples_base[:2].copy(),
                          False, 0.0)
    window = np.tile(w, (WINDOW_STEPS, 1))
    out = Refinement()(est, sc.q0, w, window=window)
    assert out.n_contacts == 1 and out.best_links[0] == link
    assert np.linalg.norm(out.centers_base[0] - point) < 5e-4
    assert Refinement(check_line_entries=False)(est, sc.q0, w, window=window).n_contacts == 2


@pytest.mark.parametrize("seed", [3, 5])
def test_single_estimate_keeps_the_tracked_contact_when_every_sample_misses_it(seed):
    sc, kin, link, point, normal, est, w = _single_case_with_samples_elsewhere(seed)
    # the hard case: no sample in the basin, and no surface or line search to find it
    untracked = Refinement(single_search=False, line_search=False)(est, sc.q0, w)
    assert np.linalg.norm(untracked.centers_base[0] - point) > 0.01
    # remembered 5 mm off (the contact slid, or the last estimate was a little off)
    tangent = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1, 0])
    start = point + 0.005 * tangent / np.linalg.norm(tangent)
    tracked = Refinement(line_search=False)(est, sc.q0, w,
                                            Anchor.from_base(kin, int(link), start))
    assert tracked.samples_base.shape == (65, 3)  # 64 samples and the tracked contact
    assert tracked.source_indices[0, 0] == -1  # the best candidate is the tracked one
    assert tracked.best_links[0] == link
    assert np.linalg.norm(tracked.centers_base[0] - point) < 1e-3
    assert tracked.cloud_base.shape == est.samples_base.shape  # still n_p published


def test_dual_estimate_keeps_the_tracked_pair_when_no_sample_pair_explains_the_wrench():
    sc = _dual_case(4, seed=5)
    kin = Kinematics()
    links, points, _, forces = sc.contacts_base(kin)
    w = contact_wrench(kin, links, points, forces)
    far = _surface_samples(kin, 64, np.random.default_rng(2), away_from=points)
    est = ContactEstimate(far, 2, 0.9, far[:2].copy(), True, 0.0)
    untracked = Refinement()(est, sc.q0, w)
    assert np.linalg.norm(untracked.centers_base - points, axis=1).max() > 0.01
    # the pair the previous window found, the true one
    pair = tuple(Anchor.from_base(kin, int(k), p) for k, p in zip(links, points))
    tracked = Refinement()(est, sc.q0, w, pair=pair)
    assert np.all(tracked.source_indices[0] == -1)  # the best candidate: the tracked pair
    assert np.all(tracked.best_links == links)
    assert np.linalg.norm(tracked.centers_base - points, axis=1).max() < 1e-3


def test_residual_check_turns_an_unexplainable_single_estimate_into_a_dual_one():
    """The classifier said single, but no single contact explains the wrench of two: with
    `single_residual_max` (on by default) the estimate is refined as dual; a true single
    stays single."""
    sc = _dual_case(4, seed=5)
    kin = Kinematics()
    links, points, _, forces = sc.contacts_base(kin)
    rng = np.random.default_rng(1)
    samples = np.concatenate([points[0] + rng.normal(0, 0.01, (40, 3)),
                              points[1] + rng.normal(0, 0.01, (24, 3))])
    as_single = ContactEstimate(samples, 1, 0.1, samples.mean(0, keepdims=True), False, 0.0)
    checked = Refinement(single_residual_max=5.0)
    dual = checked(as_single, sc.q0, contact_wrench(kin, links, points, forces))
    unchecked = Refinement(single_residual_max=None, dual_gain=None)  # the classifier decides
    assert unchecked(as_single, sc.q0, contact_wrench(kin, links, points, forces)
                     ).n_contacts == 1
    assert Refinement()(as_single, sc.q0, contact_wrench(kin, links, points, forces)
                        ).n_contacts == 2
    assert dual.n_contacts == 2 and dual.centers_base.shape == (2, 3)
    # The likelihood-ratio check alone: with a contact tracked (a second one may begin)
    by_ratio = Refinement(single_residual_max=None)
    tracked = Anchor.from_base(kin, int(links[0]), points[0])
    assert by_ratio(as_single, sc.q0, contact_wrench(kin, links, points, forces),
                    tracked).n_contacts == 2
    assert by_ratio(as_single, sc.q0, contact_wrench(kin, links[:1], points[:1], forces[:1]),
                    tracked).n_contacts == 1
    assert by_ratio(as_single, sc.q0, contact_wrench(kin, links, points, forces)
                    ).n_contacts == 1  # without history it does not act
    one = checked(as_single, sc.q0, contact_wrench(kin, links[:1], points[:1], forces[:1]))
    assert one.n_contacts == 1
    assert np.linalg.norm(one.centers_base[0] - points[0]) < 2e-3


@pytest.mark.parametrize("seed", [3, 5])
def test_single_refines_m_single_candidates_and_finds_the_contact_among_scattered_samples(
        seed):
    """60 samples spread over the whole robot and 4 within ~1.5 cm of the one contact:
    the m_single best-scored samples are refined, each from its own sample, and the best
    lands on the truth (noise-free wrench). The line of action's entries, which would
    add candidates of their own, are left out."""
    sc = ScenarioSampler().sample(np.random.default_rng(seed))
    kin = Kinematics()
    links, points, _, forces = sc.contacts_base(kin)
    links, points, forces = links[:1], points[:1], forces[:1]
    rng = np.random.default_rng(seed)
    samples = np.concatenate([_surface_samples(kin, 60, rng),
                              points[0] + rng.normal(0, 0.009, (4, 3))])
    est = ContactEstimate(samples, 1, 0.1, samples.mean(0, keepdims=True), False, 0.0)
    refinement = Refinement(m_single=16, line_search=False)
    out = refinement(est, sc.q0, contact_wrench(kin, links, points, forces))
    assert out.n_contacts == 1 and out.samples_base.shape == (16, 3)
    assert len(np.unique(out.source_indices)) == 16
    assert out.best_links[0] == links[0]
    assert np.linalg.norm(out.centers_base[0] - points[0]) < 1e-3


@pytest.mark.parametrize("seed", [3, 4, 6])
def test_the_anchors_force_finds_a_second_contact_on_the_neighbouring_link(seed):
    """Contacts on adjacent links: from one wrench the pair is not identifiable (only the
    base wrench and the joints up to the first link see both). With contact 1's force
    remembered (the force prior), the rest of the wrench is contact 2's, found among
    scattered samples and search points; with its point alone, it is not."""
    sc = _dual_case(1, seed=seed, max_gap=1)
    kin = Kinematics()
    links, points, _, forces = sc.contacts_base(kin)
    w = contact_wrench(kin, links, points, forces)
    rng = np.random.default_rng(0)
    samples = np.concatenate([points[0] + rng.normal(0, 0.01, (24, 3)),
                              _surface_samples(kin, 40, rng)])
    est = ContactEstimate(samples, 2, 0.9, points.copy(), True, 0.0)
    with_force = Anchor.from_base(kin, int(links[0]), points[0], forces[0], 0.1)
    out = Refinement()(est, sc.q0, w, with_force)
    assert np.linalg.norm(out.centers_base - points, axis=1).max() < 5e-3
    point_only = Anchor.from_base(kin, int(links[0]), points[0])
    lost = Refinement()(est, sc.q0, w, point_only)
    assert np.linalg.norm(lost.centers_base - points, axis=1).max() > 1e-2  # the case is hard


def test_an_anchored_second_contact_a_few_cm_across_the_joint_is_found():
    """Two contacts on neighbouring links 2-5 cm apart (at a joint): the second is a
    candidate though it lies nearer the anchor than ANCHOR_EXCLUSION_M, because it is
    on another link; the anchored pair lands on both."""
    sampler, kin, rng = ScenarioSampler(), Kinematics(), np.random.default_rng(7)
    while True:
        sc = sampler.sample(rng)
        if len(sc.contacts) == 2 and abs(sc.contacts[0].link - sc.contacts[1].link) == 1:
            links, points, _, forces = sc.contacts_base(kin)
            if 0.02 < np.linalg.norm(points[0] - points[1]) < 0.05:
                break
    w = contact_wrench(kin, links, points, forces)
    samples = np.concatenate([points[0] + rng.normal(0, 0.01, (40, 3)),
                              _surface_samples(kin, 24, rng)])
    est = ContactEstimate(samples, 2, 0.99, points.copy(), True, 0.0)
    anchor = Anchor.from_base(kin, int(links[0]), points[0], forces[0], 0.1)
    out = Refinement()(est, sc.q0, w, anchor, window=np.tile(w, (WINDOW_STEPS, 1)))
    assert out.n_contacts == 2 and np.all(out.best_links == links)
    assert np.linalg.norm(out.centers_base - points, axis=1).max() < 5e-3


def test_a_dual_estimate_one_contact_explains_stays_dual_when_its_force_jumped():
    """Premise (dual_residual_min raised so far that one contact "explains" any wrench):
    the classifier says dual and the count check would say single. With the anchor's
    remembered force, the single contact's force (both contacts' sum) jumped from it:
    the estimate is refined as dual, and the anchored pair, far better, is published
    (onset_gain); without onset_gain it is single. A true single contact stays single,
    whether its force is the remembered one or twice it (no pair explains it better)."""
    for seed in (3, 5):
        sc = _dual_case(4, seed=seed)
        kin = Kinematics()
        links, points, _, forces = sc.contacts_base(kin)
        rng = np.random.default_rng(0)
        w = contact_wrench(kin, links, points, forces)
        samples = np.concatenate([points[0] + rng.normal(0, 0.01, (40, 3)),
                                  _surface_samples(kin, 24, rng)])
        est = ContactEstimate(samples, 2, 0.9, points.copy(), True, 0.0)
        anchor = Anchor.from_base(kin, int(links[0]), points[0], forces[0], 0.1)
        out = Refinement(dual_residual_min=1e6)(est, sc.q0, w, anchor)
        assert out.n_contacts == 2
        assert np.linalg.norm(out.centers_base - points, axis=1).max() < 1e-3
        assert Refinement(dual_residual_min=1e6, onset_gain=None)(
            est, sc.q0, w, anchor).n_contacts == 1
    sc, _, as_dual, w = _single_contact_read_as_dual(0.9)
    kin = Kinematics()
    links, points, _, forces = sc.contacts_base(kin)
    for remembered in (forces[0], 0.5 * forces[0]):
        anchor = Anchor.from_base(kin, int(links[0]), points[0], remembered, 0.1)
        assert Refinement(dual_residual_min=1e6)(as_dual, sc.q0, w, anchor).n_contacts == 1


def _dob_rise(steps: int, onset: int) -> np.ndarray:
    """(steps,) the share of a step the DOB has closed at each sample, for a step at
    sample `onset` (negative: before the first): its first-order response."""
    return step_share(np.arange(steps) - onset + 1).min(axis=1)


def _onset_in_window_case(seed: int, onset: int | None = None):
    """No history, contacts on neighbouring links, the second begun mid-window (samples
    30-59 see both, noise-free), and a dual estimate: 24 samples around contact 1, 40
    scattered. With `onset`, the second begins at that sample and the window follows
    the DOB's first-order response to it (`observer_gains`). Returns the scenario, the
    true points (2, 3), the estimate, the last wrench and the window (T, 13)."""
    sc = _dual_case(1, seed=seed, max_gap=1)
    kin = Kinematics()
    links, points, _, forces = sc.contacts_base(kin)
    first = contact_wrench(kin, links[:1], points[:1], forces[:1])
    both = contact_wrench(kin, links, points, forces)
    window = np.vstack([np.tile(first, (30, 1)), np.tile(both, (WINDOW_STEPS - 30, 1))])
    if onset is not None:
        window = first + _dob_rise(WINDOW_STEPS, onset)[:, None] * (both - first)
        both = window[-1]
    rng = np.random.default_rng(0)
    samples = np.concatenate([points[0] + rng.normal(0, 0.01, (24, 3)),
                              _surface_samples(kin, 40, rng)])
    est = ContactEstimate(samples, 2, 0.9, points.copy(), True, 0.0)
    return sc, points, est, both, window


@pytest.mark.parametrize("seed", [3, 4])
def test_a_dual_estimate_one_contact_explains_stays_dual_when_its_window_shows_the_onset(seed):
    """Premise (dual_residual_min raised so far that one contact "explains" any wrench):
    no history, the classifier says dual, contacts on neighbouring links, the second
    begun mid-window. The window's settled oldest samples anchor contact 1 and the pair
    from there is far better than one contact: dual, on both (onset_gain); without
    onset_gain, single."""
    sc, points, est, both, window = _onset_in_window_case(seed)
    out = Refinement(dual_residual_min=1e6)(est, sc.q0, both, window=window)
    assert out.n_contacts == 2
    assert np.linalg.norm(out.centers_base - points, axis=1).max() < 5e-3
    off = Refinement(dual_residual_min=1e6, onset_gain=None)
    assert off(est, sc.q0, both, window=window).n_contacts == 1


def test_a_tracked_pair_stays_dual_through_a_window_the_classifier_reads_as_single():
    """A weak second contact (0.7 N, DOB noise on the wrench) that one contact nearly
    explains; the classifier says single. With the pair tracked from the last window,
    two contacts that explain the wrench 3.3x better than one (TRACKED_DUAL_GAIN) are
    kept; without the pair, or with tracked_dual_gain off (DUAL_GAIN's 33x), single."""
    sc = _dual_case(4, seed=5)
    kin = Kinematics()
    links, points, _, forces = sc.contacts_base(kin)
    rng = np.random.default_rng(0)
    noise = rng.normal(0, 1, 13) * observer_noise_sigma()
    samples = np.concatenate([points[0] + rng.normal(0, 0.01, (40, 3)),
                              _surface_samples(kin, 24, rng)])
    weak = np.stack([forces[0], 0.05 * forces[1]])
    w = contact_wrench(kin, links, points, weak) + noise
    est = ContactEstimate(samples, 1, 0.1, points[:1].copy(), True, 0.0)
    anchor = Anchor.from_base(kin, int(links[0]), points[0], forces[0], 0.1)
    pair = (anchor, Anchor.from_base(kin, int(links[1]), points[1], weak[1], 0.1))
    kept = Refinement()(est, sc.q0, w, anchor, pair)
    assert kept.n_contacts == 2  # 0.7 N in the noise: its point known to about a cm
    error = np.linalg.norm(kept.centers_base - points, axis=1)
    assert error[0] < 2e-3 and error[1] < 0.02
    assert Refinement(tracked_dual_gain=None)(est, sc.q0, w, anchor, pair).n_contacts == 1
    assert Refinement()(est, sc.q0, w, anchor).n_contacts == 1


def _exit_point(kin: Kinematics, link: int, point: np.ndarray, force: np.ndarray
                ) -> np.ndarray | None:
    """A point of the same link on the contact force's line of action, 2 cm or more from
    the contact (where the line leaves the link), within 1.5 mm of it; None if none."""
    pos, rot = kin.link_poses()
    n = 200_000
    links, local, _ = robot_surface().sample(n, np.random.default_rng(0), np.full(n, link))
    rel = to_base(links, local, pos, rot) - point
    u = force / np.linalg.norm(force)
    off_line = np.linalg.norm(rel - (rel @ u)[:, None] * u, axis=1)
    off_line[np.linalg.norm(rel, axis=1) < 0.02] = np.inf
    i = int(np.argmin(off_line))
    return point + rel[i] if off_line[i] < 1.5e-3 else None


@pytest.mark.parametrize("seed", [1, 4])
def test_the_friction_cone_tells_the_contact_from_the_far_side_of_its_line_of_action(seed):
    """A single contact's wrench is explained exactly by any point of its force's line of
    action on the same link: one candidate starts at the contact, one where the line
    leaves the link. Both refine to a zero residual; only the contact's force pushes, so
    the friction-cone ranking (default) picks it, where the residual alone picked the
    other in these cases."""
    sc = ScenarioSampler().sample(np.random.default_rng(seed))
    kin = Kinematics()
    links, points, _, forces = sc.contacts_base(kin)
    exit_point = _exit_point(kin, int(links[0]), points[0], forces[0])
    assert exit_point is not None
    samples = np.stack([points[0] + 0.002 * np.cross(forces[0], [0, 0, 1])
                        / np.linalg.norm(forces[0]), exit_point])
    est = ContactEstimate(samples, 1, 0.1, samples[:1], False, 0.0)
    w = contact_wrench(kin, links[:1], points[:1], forces[:1])
    by_cone = Refinement()(est, sc.q0, w)
    assert np.all(by_cone.residuals < 1e-3)  # both explain the wrench
    assert np.linalg.norm(by_cone.centers_base[0] - points[0]) < 1e-3
    by_residual = Refinement(cone_select=False)(est, sc.q0, w)
    assert np.linalg.norm(by_residual.centers_base[0] - points[0]) > 0.02


def _single_contact_read_as_dual(p_dual: float):
    """A single contact's noise-free wrench and a dual estimate of it with probability
    p_dual: 40 samples around the contact, 24 scattered on the surface."""
    sc = ScenarioSampler().sample(np.random.default_rng(3))
    kin = Kinematics()
    links, points, _, forces = sc.contacts_base(kin)
    rng = np.random.default_rng(2)
    samples = np.concatenate([points[0] + rng.normal(0, 0.01, (40, 3)),
                              _surface_samples(kin, 24, rng)])
    as_dual = ContactEstimate(samples, 2, p_dual, samples[:2].copy(), True, 0.0)
    return sc, points[0], as_dual, contact_wrench(kin, links[:1], points[:1], forces[:1])


def test_a_dual_estimate_that_one_contact_explains_is_published_as_single():
    """The classifier said dual (a force that changed within the window looks like a
    second onset); one contact explains the wrench down to the noise: with the count
    check (default) the estimate is single and on the contact."""
    sc, point, as_dual, w = _single_contact_read_as_dual(0.9)
    out = Refinement()(as_dual, sc.q0, w)
    assert out.n_contacts == 1
    assert np.linalg.norm(out.centers_base[0] - point) < 2e-3
    assert Refinement(dual_residual_min=None)(as_dual, sc.q0, w).n_contacts == 2


def test_a_dual_estimate_the_classifier_is_sure_of_in_a_steady_window_is_not_checked():
    """The same wrench with p_dual 0.99 (>= CONFIDENT_DUAL_P) in a window whose force is
    steady: it stays dual. Checked as single (and so single) as at p_dual 0.9: when the
    window's force grew by 20 % (what the classifier reads as a second onset), without a
    window, or with keep_confident_duals off."""
    sc, _, sure, w = _single_contact_read_as_dual(0.99)
    steady = np.tile(w, (WINDOW_STEPS, 1))
    ramp = steady * np.linspace(0.8, 1.0, WINDOW_STEPS)[:, None]
    assert Refinement()(sure, sc.q0, w, window=steady).n_contacts == 2
    assert Refinement()(sure, sc.q0, w, window=ramp).n_contacts == 1
    assert Refinement()(sure, sc.q0, w).n_contacts == 1
    off = Refinement(keep_confident_duals=False)
    assert off(sure, sc.q0, w, window=steady).n_contacts == 1


@pytest.mark.parametrize("seed", [3, 4, 6])
def test_a_second_onset_inside_the_window_anchors_contact_1_on_the_samples_before_it(seed):
    """No history, contacts on adjacent links, the second beginning mid-window: the
    window's oldest samples see contact 1 alone, which one contact explains; anchored on
    that point and force, the pair lands on the truth. The last sample alone does not
    tell the pair (`window_anchor=False`)."""
    sc, points, est, both, window = _onset_in_window_case(seed)
    out = Refinement()(est, sc.q0, both, window=window)
    assert np.linalg.norm(out.centers_base - points, axis=1).max() < 5e-3
    blind = Refinement(window_anchor=False)(est, sc.q0, both, window=window)
    assert np.linalg.norm(blind.centers_base - points, axis=1).max() > 1e-2
    steady = Refinement()(est, sc.q0, both, window=np.tile(both, (WINDOW_STEPS, 1)))
    assert np.allclose(steady.centers_base, blind.centers_base)  # no onset: no anchor


@pytest.mark.parametrize("seed", [3, 4])
def test_a_second_onset_within_the_windows_first_samples_still_anchors_contact_1(seed):
    """The case above, the second contact beginning at the window's sample 5 (it has
    moved the samples from there on, the DOB's first-order response): the first few
    samples are still settled, contact 1 anchors the pair, and the pair lands on the
    truth; without the window's anchor it does not."""
    sc, points, est, both, window = _onset_in_window_case(seed, onset=5)
    out = Refinement()(est, sc.q0, both, window=window)
    assert np.linalg.norm(out.centers_base - points, axis=1).max() < 5e-3
    blind = Refinement(window_anchor=False)(est, sc.q0, both, window=window)
    assert np.linalg.norm(blind.centers_base - points, axis=1).max() > 1e-2


def test_a_window_is_settled_unless_the_dob_is_still_rising_to_an_onset_before_it():
    """settled_onset: a flat window, and one whose second contact begins at its sample 5
    (first-order response), are settled; one whose only contact began 5 samples before
    the window (the DOB still rising through it) is not, nor at 10; by 60 samples before
    (a gap of 0.2 % at the oldest sample) it is. With the DOB's noise, white (its
    samples are correlated: their differences are smaller)."""
    sc = _dual_case(1, seed=3, max_gap=1)
    kin = Kinematics()
    links, points, _, forces = sc.contacts_base(kin)
    first = contact_wrench(kin, links[:1], points[:1], forces[:1])
    second = contact_wrench(kin, links[1:], points[1:], forces[1:])
    sigma = DEFAULT_NOISE.sigma_wrench()  # the refinement's weights
    noise = np.random.default_rng(0).normal(0, 1, (WINDOW_STEPS, 13)) * observer_noise_sigma()
    flat = np.tile(first, (WINDOW_STEPS, 1)) + noise
    assert settled_onset(flat, sigma)
    assert settled_onset(flat + _dob_rise(WINDOW_STEPS, 5)[:, None] * second, sigma)
    for before, settled in ((5, False), (10, False), (60, True)):
        rising = _dob_rise(WINDOW_STEPS + before, 0)[before:, None] * first + noise
        assert settled_onset(rising, sigma) == settled, before


@pytest.mark.parametrize(("seed", "shares"), [(5, (0.1, 0.19)), (13, (0.1,))])
def test_a_single_estimate_of_a_window_whose_second_contact_just_began_is_dual(seed, shares):
    """No history; the second contact began one or two samples before the window's end
    (the DOB has seen 10 / 19 % of it, `seen_share`), the classifier says single, and
    one contact explains the last sample below the residual checks (without
    onset_gain: single). With it, the window's settled oldest samples anchor contact 1
    and the increment is contact 2's: the pair is published, on both contacts."""
    sc = _dual_case(4, seed=seed)
    kin = Kinematics()
    links, points, _, forces = sc.contacts_base(kin)
    first = contact_wrench(kin, links[:1], points[:1], forces[:1])
    second = contact_wrench(kin, links[1:], points[1:], forces[1:])
    window = np.tile(first, (WINDOW_STEPS, 1))
    window[-len(shares):] += np.array(shares)[:, None] * second
    rng = np.random.default_rng(0)
    samples = np.concatenate([points[0] + rng.normal(0, 0.01, (40, 3)),
                              _surface_samples(kin, 24, rng)])
    est = ContactEstimate(samples, 1, 0.1, points[:1].copy(), True, 0.0)
    assert Refinement(onset_gain=None)(est, sc.q0, window[-1], window=window).n_contacts == 1
    out = Refinement()(est, sc.q0, window[-1], window=window)
    assert out.n_contacts == 2 and np.all(out.best_links == links)
    assert np.linalg.norm(out.centers_base - points, axis=1).max() < 5e-3


def test_switch_cost_keeps_the_tracked_contact_unless_another_explains_the_wrench_better():
    """The tracked contact (refined again) is preferred by switch_cost over candidates
    elsewhere: with the samples on the contact and the tracked point 12 cm away on the
    same link, the samples win at the default cost (they explain the wrench, the tracked
    point cannot), and an absurd cost keeps the tracked point (without the surface
    search: with it, a tracked point that cannot explain the wrench gives way to the one
    contact the search finds); pairs match either way."""
    sc, kin, link, point, normal, _, w = _single_case_with_samples_elsewhere(3)
    rng = np.random.default_rng(4)
    near = point + rng.normal(0, 0.003, (16, 3))
    est = ContactEstimate(near, 1, 0.1, near.mean(0, keepdims=True), False, 0.0)
    tangent = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1, 0])
    wrong = Anchor.from_base(kin, int(link), point + 0.12 * tangent / np.linalg.norm(tangent))
    default = Refinement()(est, sc.q0, w, wrong)
    assert np.linalg.norm(default.centers_base[0] - point) < 1e-3
    stubborn = Refinement(switch_cost=1e9, single_search=False)(est, sc.q0, w, wrong)
    assert stubborn.source_indices[0, 0] == -1  # the tracked candidate
    assert np.linalg.norm(stubborn.centers_base[0] - point) > 0.01
    searched = Refinement(switch_cost=1e9)(est, sc.q0, w, wrong)
    assert searched.n_contacts == 1
    assert np.linalg.norm(searched.centers_base[0] - point) < 1e-3
    pairs = np.array([[[0, 0, 0], [1, 0, 0]], [[1, 0, 0.001], [0, 0.001, 0]],
                      [[0, 0, 0], [1, 0.05, 0]], [[0, 0, 0], [1, 0, 0]]], dtype=float)
    assert away_from_last(pairs).tolist() == [False, False, True, False]


def blob_case(seed: int):
    """Two contacts at least 4 links apart and their noise-free wrench; samples (64, 3):
    a blob of 24 around contact 1 and 40 points scattered at least 10 cm from both, so
    that no sample is near contact 2. Returns (scenario, links, points, w_hat, samples)."""
    sc = _dual_case(4, seed=seed)
    kin = Kinematics()
    links, points, _, forces = sc.contacts_base(kin)
    w = contact_wrench(kin, links, points, forces)
    rng = np.random.default_rng(0)
    samples = np.concatenate([points[0] + rng.normal(0, 0.01, (24, 3)),
                              _surface_samples(kin, 40, rng, away_from=points)])
    return sc, links, points, w, samples


@pytest.mark.parametrize("seed", [3, 5, 11])
def test_pair_search_finds_both_contacts_when_no_sample_is_near_the_second(seed):
    """No history; the samples are a blob around contact 1 and points scattered at least
    10 cm from both contacts, so no k-means pairing of samples starts near contact 2.
    The pair search (contact 1 at the samples, contact 2 at the search points, ~3 cm
    apart) starts a pair near both, and the refined best pair explains the noise-free
    wrench to a tenth of the noise, within 1.5 cm of each contact (with no prior around
    its start it slides along the nearly flat valley of pairs that explain the wrench:
    4 iterations end 0-11 mm from the truth on these seeds, 16 reach it); without the
    search contact 2 is missed by more than 10 cm. (Not every case: where another pair
    explains the wrench as well, the search can rank it first; Table I measures how
    often.)"""
    sc, links, points, w, samples = blob_case(seed)
    est = ContactEstimate(samples, 2, 0.9, points.copy(), False, 0.0)
    searched = Refinement()(est, sc.q0, w)
    assert np.all(searched.best_links == links)
    assert searched.residuals[0] < 0.1
    assert np.linalg.norm(searched.centers_base - points, axis=1).max() < 0.015
    assert (searched.source_indices[:, 1] == -2).any()  # contact 2 from a search point
    blind = Refinement(pair_search=0)(est, sc.q0, w)
    assert np.linalg.norm(blind.centers_base - points, axis=1).max() > 0.1


def test_a_candidate_on_the_face_beside_an_edge_is_scored_with_the_contacts_cone():
    """A contact at an edge of the faceted shell, its force inside its face's cone but
    10 degrees or more outside the cone of a face 4 mm or less away; a candidate on that
    face (left where it is: no iterations, no searches, no count check) explains the
    wrench nearly as well by least squares. Scored with its own face's cone alone, it
    pulls; with the cones of the faces around it (`edge_normals`), its objective is the
    least-squares one, far lower."""
    sampler, kin, surface = ScenarioSampler(), Kinematics(), robot_surface()
    for seed in range(50):
        sc = sampler.sample(np.random.default_rng(seed))
        links, points, _, forces = sc.contacts_base(kin)
        contact = sc.contacts[0]
        mesh = surface.meshes[contact.link]
        centres = mesh.vertices[mesh.faces].mean(1)
        near = np.argsort(np.linalg.norm(centres - contact.point_link, axis=1))[:8]
        near = near[np.linalg.norm(centres[near] - contact.point_link, axis=1) < 4e-3]
        pos, rot = kin.link_poses()
        normals = surface.face_normals_link(contact.link, near) @ rot[contact.link].T
        angle = np.degrees(np.arccos(-normals @ forces[0] / np.linalg.norm(forces[0])))
        outside = angle > np.degrees(np.arctan(FRICTION_MU)) + 10.0  # far out of its cone
        if outside.any():
            break
    face = near[np.flatnonzero(outside)[0]]
    point = to_base(np.array([contact.link]), centres[face][None], pos, rot)
    samples = np.repeat(point, 64, axis=0)
    est = ContactEstimate(samples, 1, 0.0, point.copy(), False, 0.0)
    w = contact_wrench(kin, links[:1], points[:1], forces[:1])
    fixed = {"refiner": SurfaceRefiner(iterations=0), "line_search": False,
             "single_search": False, **count_check_settings(False)}
    with_edges = Refinement(**fixed)(est, sc.q0, w)
    without = Refinement(edge_normals=False, **fixed)(est, sc.q0, w)
    ls = with_edges.residuals[0] ** 2
    assert with_edges.best.objective == pytest.approx(ls, rel=1e-6, abs=1e-9)
    assert without.best.objective > 10 * ls + 1.0


def test_the_pair_search_refines_m_pairs_however_unevenly_the_samples_split():
    """No history; 60 samples around contact 1 and 4 around contact 2: the k-means
    pairing could pair only 4 (the smaller cluster), the pair search refines m pairs
    (contact 2 also starts at search points), and so does it with another m."""
    sc = _dual_case(4, seed=5)
    kin = Kinematics()
    links, points, _, forces = sc.contacts_base(kin)
    w = contact_wrench(kin, links, points, forces)
    rng = np.random.default_rng(1)
    samples = np.concatenate([points[0] + rng.normal(0, 0.01, (60, 3)),
                              points[1] + rng.normal(0, 0.01, (4, 3))])
    est = ContactEstimate(samples, 2, 0.9, points.copy(), False, 0.0)
    for m in (32, 12):
        out = Refinement(m=m)(est, sc.q0, w)
        assert out.n_contacts == 2 and len(out.residuals) == m
    assert len(Refinement(pair_search=0)(est, sc.q0, w).residuals) == 4
    # with contact 1 anchored, m_anchored pairs (contact 2's completions), not m
    anchor = Anchor.from_base(kin, int(links[0]), points[0])
    out = Refinement(m=32, m_anchored=12)(est, sc.q0, w, anchor)
    assert out.n_contacts == 2 and len(out.residuals) == 12
    assert np.all(out.source_indices[:, 0] == -1)


@pytest.mark.parametrize("seed", [3, 4])
def test_the_windows_onset_anchors_contact_1_on_its_line_of_action_when_no_sample_is_near(
        seed):
    """The onset case of the test above, but every sample 10 cm or more from both
    contacts (CDM draws for the whole window): the oldest sample's line of action enters
    the robot at contact 1, which anchors the pair, and the pair lands on the truth;
    without the line's entries (`line_search=False`) the anchor starts from the samples
    and the pair misses by more than 1 cm."""
    sc, points, _, both, window = _onset_in_window_case(seed)
    kin = Kinematics()
    sc.contacts_base(kin)  # kin at the scenario's q
    far = _surface_samples(kin, 64, np.random.default_rng(0), away_from=points)
    est = ContactEstimate(far, 2, 0.9, points.copy(), True, 0.0)
    out = Refinement()(est, sc.q0, both, window=window)
    assert out.n_contacts == 2
    assert np.linalg.norm(out.centers_base - points, axis=1).max() < 5e-3
    off = Refinement(line_search=False)(est, sc.q0, both, window=window)
    assert np.linalg.norm(off.centers_base - points, axis=1).max() > 1e-2


def _fixed_point_case(seed: int, motion_rad: float):
    """One contact (the scenario's more distal) whose force turns by ~40 degrees and grows
    1.5x between the window's
    oldest sample (at q_first) and its newest (at q = q_first + motion_rad on every
    joint), noise-free; the refined single candidates of the newest wrench."""
    sc = _dual_case(4, seed=seed)
    kin, ref = Kinematics(), Refinement()
    q_first = np.asarray(sc.q0, float)
    q = q_first + motion_rad
    i, c = max(enumerate(sc.contacts), key=lambda ic: ic[1].link)  # the distal one
    kin.update(q_first)
    pos, rot = kin.link_poses()
    point_first = to_base(np.array([c.link]), c.point_link[None], pos, rot)
    force = np.asarray(sc.contacts_base(kin)[3][i], float)
    w_first = contact_wrench(kin, np.array([c.link]), point_first, force[None])
    kin.update(q)
    pos, rot = kin.link_poses()
    point = to_base(np.array([c.link]), c.point_link[None], pos, rot)
    turned = 1.5 * (force + 0.8 * np.linalg.norm(force) * np.cross(force, [0, 0, 1])
                    / max(np.linalg.norm(np.cross(force, [0, 0, 1])), 1e-9))
    w_last = contact_wrench(kin, np.array([c.link]), point, turned[None])
    window = np.vstack([np.tile(w_first, (30, 1)), np.tile(w_last, (WINDOW_STEPS - 30, 1))])
    out = ref.refiner.refine(kin, w_last, np.array([[c.link]]), point[None])
    return ref, kin, q, q_first, w_last, window, out


@pytest.mark.parametrize("seed", [3, 4])
def test_one_contact_whose_force_changes_explains_its_whole_window_at_one_point(seed):
    """The window's oldest sample, at its own q, is explained by the newest's refined
    point with a force of its own; ignoring 0.05 rad of motion between them it is not
    (the kinematics is left at q either way)."""
    ref, kin, q, q_first, w_last, window, out = _fixed_point_case(seed, 0.05)
    assert ref._fixed_point_explains(kin, q, w_last, window, out, q_first)
    assert np.allclose(kin.q, q)
    assert not ref._fixed_point_explains(kin, q, w_last, window, out, None)


@pytest.mark.parametrize("seed", [3, 4])
def test_a_confident_dual_stays_dual_when_no_single_point_explains_its_whole_window(
        seed):
    """Contacts on neighbouring links, the second begun mid-window, the classifier sure
    of two (p_dual 0.99), and one contact "explains" the newest wrench (dual_residual_min
    raised): no single point explains the oldest sample too, so the estimate stays dual
    with neither the onset trial (onset_gain off) nor the confident-dual rule (the force
    is not steady); without `fixed_point_check` it is single; with p_dual 0.9 (not
    confident) it is single."""
    sc, points, est, both, window = _onset_in_window_case(seed)
    sure = ContactEstimate(est.samples_base, 2, 0.99, points.copy(), True, 0.0)
    kw = dict(dual_residual_min=1e6, onset_gain=None)
    assert Refinement(**kw)(sure, sc.q0, both, window=window,
                            window_q_first=sc.q0).n_contacts == 2
    assert Refinement(**kw, fixed_point_check=False)(
        sure, sc.q0, both, window=window, window_q_first=sc.q0).n_contacts == 1
    assert Refinement(**kw)(est, sc.q0, both, window=window,
                            window_q_first=sc.q0).n_contacts == 1



def _steady_pair_with_motion(seed: int, motion_rad: float = 0.03):
    """Two contacts 1-3 links apart, steady (the same base forces at both instants), the
    robot moved motion_rad on every joint between the window's oldest sample (q_first)
    and its newest (q); noise-free. Samples: a 2 cm blob around each contact. Returns
    (estimate, q, q_first, w_last, window, links (2,), points (2, 3) at q)."""
    kin, q_first, q, links, points, _, forces, _, w_last = _two_instant_case(seed, motion_rad)
    local = to_link(links, points, *kin.link_poses())
    kin.update(q_first)
    w_first = contact_wrench(kin, links, to_base(links, local, *kin.link_poses()), forces)
    window = np.vstack([np.tile(w_first, (30, 1)), np.tile(w_last, (WINDOW_STEPS - 30, 1))])
    rng = np.random.default_rng(seed)
    samples = np.concatenate([p + rng.normal(0, 0.02, (32, 3)) for p in points])
    return ContactEstimate(samples, 2, 0.99, points.copy(), False, 0.0), q, q_first, \
        w_last, window, links, points


@pytest.mark.parametrize("seed", [1, 4, 8])
def test_two_instants_publish_both_contacts_where_one_instant_leaves_a_family(seed):
    """Contacts on links 1-3 apart leave a family of pairs that explain the newest wrench;
    0.03 rad of motion, the oldest sample at its own q, tells the true pair from the
    family: with two instants each contact has a published point within 2 mm, with the
    newest sample alone some contact has none within 3 mm (not every case: on seeds 3
    and 6 of this generator neither finds both)."""
    est, q, q_first, w_last, window, _, points = _steady_pair_with_motion(seed)
    kw = dict(window=window, window_q_first=q_first)
    both = Refinement()(est, q, w_last, **kw).cloud_base
    newest = Refinement(two_instants=False)(est, q, w_last, **kw).cloud_base
    assert np.linalg.norm(both[:, None] - points[None], axis=2).min(0).max() < 0.002
    assert np.linalg.norm(newest[:, None] - points[None], axis=2).min(0).max() > 0.003


def test_two_instants_leave_estimates_with_history_and_steep_windows_alone():
    """With a tracked pair, in a window whose wrench changes by more than
    TWO_INSTANT_CHANGE_MAX (a second contact still rising), in one whose oldest sample
    no pair of fixed points explains with the newest (5 sigma off at random: the best
    fit is then above TWO_INSTANT_FIT_MAX), or without the oldest sample's q, the
    published cloud is the one of the lever off (the newest sample's cover); in the
    calm window without history it is not."""
    est, q, q_first, w_last, window, links, points = _steady_pair_with_motion(1)
    kin = Kinematics()
    kin.update(q)
    pair = tuple(Anchor.from_base(kin, int(link), p) for link, p in zip(links, points))
    steep = window.copy()
    steep[0] = w_last - 2 * TWO_INSTANT_CHANGE_MAX * DEFAULT_NOISE.sigma_wrench() / np.sqrt(13)
    assert np.linalg.norm((w_last - steep[0]) / DEFAULT_NOISE.sigma_wrench()) \
        > TWO_INSTANT_CHANGE_MAX
    turned = window.copy()
    off_model = np.random.default_rng(0).normal(size=13)
    turned[0] = window[0] + 5 * DEFAULT_NOISE.sigma_wrench() * off_model / np.linalg.norm(
        off_model)
    for kw in (dict(window=window, window_q_first=q_first, pair=pair),
               dict(window=steep, window_q_first=q_first),
               dict(window=turned, window_q_first=q_first),
               dict(window=window)):
        on = Refinement()(est, q, w_last, **kw).cloud_base
        off = Refinement(two_instants=False)(est, q, w_last, **kw).cloud_base
        assert np.array_equal(on, off)
    kw = dict(window=window, window_q_first=q_first)
    assert not np.array_equal(Refinement()(est, q, w_last, **kw).cloud_base,
                              Refinement(two_instants=False)(est, q, w_last, **kw).cloud_base)
