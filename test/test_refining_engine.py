"""Algorithm 2 with the refined output (cdm_ros/inference/refining_engine.py)."""

from __future__ import annotations

import numpy as np
import pytest

from cdm_ros.dataset.generate import trajectory_rng
from cdm_ros.dataset.segments import TrajectoryGenerator
from cdm_ros.eval.experiments import TABLE3_ENDS, make_window
from cdm_ros.inference.engine import CDMEngine
from cdm_ros.inference.refinement import Refinement
from cdm_ros.inference.refining_engine import RefiningEngine
from cdm_ros.inference.tracked import Anchor
from cdm_ros.robot.kinematics import Kinematics


@pytest.fixture(scope="module")
def dual_windows():
    gen, kin = TrajectoryGenerator(), Kinematics()
    for j in range(20):
        scenario, rec, w_hat = gen.simulate(trajectory_rng(1997, j))
        if len(scenario.contacts) == 2:
            second = scenario.contacts[1].start_step
            return [make_window(rec, w_hat, int(e), second, kin) for e in TABLE3_ENDS]
    pytest.fail("no dual-contact scenario drawn")


def test_refining_engine_tracks_the_single_contact_and_the_pair_and_forgets_on_reset(
        dual_windows):
    engine = RefiningEngine(CDMEngine(seed=0))
    assert engine.anchor is None and engine.pair is None
    kin = engine.refinement.checker.kin
    duals_after_dual = 0
    for win in dual_windows:
        had_anchor, had_pair = engine.anchor is not None, engine.pair is not None
        _, refined = engine.refine_step(win.obs)
        kin.update(win.q)
        pos, rot = kin.link_poses()
        remembered = [engine.anchor] if refined.n_contacts == 1 else list(engine.pair or [])
        assert len(remembered) == refined.n_contacts  # the best refined contacts
        for anchor, link, centre in zip(remembered, refined.best_links,
                                        refined.centers_base):
            assert anchor.link == link
            assert np.allclose(rot[link] @ anchor.point_link + pos[link], centre)
        if refined.n_contacts == 1:
            assert engine.pair is None
            if had_anchor:  # the anchor was refined again as one more candidate
                assert (refined.source_indices[:, 0] == -1).sum() == 1
        elif had_anchor:  # a dual estimate pairs the anchor with a sample
            assert np.all(refined.source_indices[:, 0] == -1)
        if refined.n_contacts == 2 and had_pair:  # the tracked pair: one more candidate
            assert np.all(refined.source_indices == -1, axis=1).any()
            duals_after_dual += 1
    assert engine.anchor is not None  # the trajectory starts with a single contact
    assert duals_after_dual > 0
    engine.reset_history()
    assert engine.anchor is None and engine.pair is None
    assert not engine.engine.history.informed


def test_a_single_estimate_whose_force_jumped_waits_for_a_second_before_it_is_the_anchor():
    """In the window where a second contact begins, the classifier may still read one:
    that estimate's force jumped from the anchor's. It is held back (the anchor stays
    the clean one); a second single estimate agreeing with it makes it the anchor (the
    contact's force did change). A small change updates the anchor at once."""
    engine = RefiningEngine(None, Refinement())
    kin = Kinematics()
    kin.update(np.zeros(7))
    clean = Anchor.from_base(kin, 6, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 10.0]), 0.1)
    jumped = Anchor.from_base(kin, 6, np.array([0.0, 0.03, 1.0]), np.array([3.0, 0, 12.0]), 0.1)
    engine._update_anchor(clean)
    engine._update_anchor(Anchor.from_base(kin, 6, np.array([0.0, 0.0, 1.0]),
                                           np.array([0.0, 0.05, 10.0]), 0.1))
    assert engine.anchor.force_base[1] == 0.05 and engine.anchor_holds == 0  # small change
    engine._update_anchor(jumped)
    assert engine.anchor.force_base[1] == 0.05 and engine.anchor_holds == 1  # held back
    engine._update_anchor(jumped)  # confirmed by the next single estimate
    assert engine.anchor is jumped
    off = RefiningEngine(None, Refinement(force_prior_n_per_s=None))
    off._update_anchor(clean)
    off._update_anchor(jumped)
    assert off.anchor is jumped  # without the force prior the latest single is the anchor


def test_the_published_estimate_describes_the_refined_cloud_not_the_raw_samples():
    gen, kin = TrajectoryGenerator(), Kinematics()
    _, rec, w_hat = gen.simulate(trajectory_rng(1999, 0))
    engine = RefiningEngine(CDMEngine(seed=0))
    window = make_window(rec, w_hat, int(TABLE3_ENDS[2]), None, kin)
    est = engine.step(window.obs)
    assert est.link_distance is None  # the raw samples' distances are not this cloud's
    nearest = np.argmin(np.linalg.norm(
        est.samples_base[:, None] - est.centers_base[None], axis=2), axis=1)
    assert np.array_equal(est.labels, nearest) and est.labels.max() < est.n_contacts


def test_a_deadline_the_inference_used_up_skips_the_refinement_and_keeps_the_tracked(
        dual_windows):
    """With less than refine_min_s left after the inference, the step publishes the
    engine's own estimate marked degraded, counts it, and keeps the tracked contacts;
    with refine_min_s 0 (the default) the refinement runs past any deadline."""
    import time

    always = RefiningEngine(CDMEngine(seed=0))
    assert always.refine_min_s == 0
    est = always.step(dual_windows[1].obs, deadline_s=time.perf_counter())
    assert always.unrefined == 0 and est.link_distance is None  # refined
    engine = RefiningEngine(CDMEngine(seed=0), refine_min_s=0.003)
    engine.step(dual_windows[0].obs)  # a refined single contact: the anchor
    anchor = engine.anchor
    assert anchor is not None
    est = engine.step(dual_windows[1].obs, deadline_s=time.perf_counter())
    assert est.degraded and engine.unrefined == 1
    assert est.samples_base.shape == (64, 3) and est.link_distance is not None  # raw
    assert engine.anchor.link == anchor.link
    assert np.array_equal(engine.anchor.point_link, anchor.point_link)
    fresh = engine.step(dual_windows[2].obs, deadline_s=time.perf_counter() + 10.0)
    assert engine.unrefined == 1 and fresh.link_distance is None  # refined again
