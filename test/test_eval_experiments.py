"""Table III scoring: an output too small to score is that method's failure, not a crash;
C-RMSE beside itself over the contacts that no other place explains as well; Table I
beside itself over the windows whose contacts the DOB has seen."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cdm_ros.eval.experiments import Results, score_table3_output, summary

TRUTH = np.array([[0.1, 0.0, 0.3], [0.0, 0.2, 0.5]])


def test_an_empty_output_is_a_counted_failure() -> None:
    out = score_table3_output(np.zeros((0, 3)), None, TRUTH)
    assert out["failed"] == 1.0
    assert all(math.isnan(out[k]) for k in ("m_rmse", "c_rmse_1", "c_rmse_2"))


def test_one_point_for_two_contacts_is_a_failure_with_its_m_rmse() -> None:
    out = score_table3_output(TRUTH[:1], None, TRUTH)
    assert out["failed"] == 1.0 and math.isnan(out["c_rmse_1"])
    assert out["m_rmse"] == np.linalg.norm(TRUTH[1] - TRUTH[0]) / 2


def test_own_centres_of_the_wrong_count_are_counted_and_the_samples_scored() -> None:
    samples = np.repeat(TRUTH, 10, axis=0)
    out = score_table3_output(samples, TRUTH[:1], TRUTH)
    assert out["wrong_count"] == 1.0 and out["failed"] == 0.0
    assert out["c_rmse_1"] < 1e-12 and out["c_rmse_2"] < 1e-12


def test_a_good_output_scores_its_own_centres() -> None:
    out = score_table3_output(np.repeat(TRUTH, 5, axis=0), TRUTH + 0.01, TRUTH)
    assert out["failed"] == 0.0 and out["wrong_count"] == 0.0
    assert np.isclose(out["c_rmse_1"], 0.01 * np.sqrt(3))


def test_table3_splits_c_rmse_by_whether_a_rival_explains_the_contact_as_well() -> None:
    """C-RMSE-j over all trajectories and over those whose true contact j no other place
    explains as well (the ambiguous ones counted); a single-contact trajectory has no
    C-RMSE-2 and no second rival."""
    results = Results()
    rows = results.table3["cdm_his_refined"]
    for c1, c2, a1, a2 in ((0.001, 0.002, 0.0, 0.0), (0.07, 0.004, 1.0, 0.0),
                           (0.003, 0.05, 0.0, 1.0), (0.002, np.nan, 0.0, 0.0)):
        for key, value in (("m_rmse", 0.01), ("c_rmse_1", c1), ("c_rmse_2", c2),
                           ("failed", 0.0), ("wrong_count", 0.0), ("ambiguous_1", a1),
                           ("ambiguous_2", a2), ("n_true", 1.0 if np.isnan(c2) else 2.0)):
            rows[key].append(value)
    t3 = summary(results)["table3"]["cdm_his_refined"]
    assert t3["ambiguous_1"] == 1 and t3["ambiguous_2"] == 1 and t3["dual"] == 3
    assert t3["c_rmse_1_cm"] == pytest.approx((0.1 + 7.0 + 0.3 + 0.2) / 4)
    assert t3["c_rmse_1_identifiable_cm"] == pytest.approx(0.2)  # a single contact too
    assert t3["c_rmse_2_identifiable_cm"] == pytest.approx(0.3)


def test_table1_figures_over_the_windows_whose_contacts_the_dob_has_seen() -> None:
    """A window whose second contact the DOB has not seen yet counts in the table and is
    left out of the visible-only figures."""
    results = Results()
    rows = results.table1_refined["trans_dual"]
    for m, failed, seen in ((0.004, False, True), (0.10, True, False), (0.006, False, True)):
        for key, value in (("m_rmse", m), ("failure", failed), ("visible", seen),
                           ("qp_error", 0.1), ("jts_error", 0.1), ("base_f_error", 0.1),
                           ("base_t_error", 0.1), ("coverage", seen)):
            rows[key].append(value)
    row = summary(results)["table1_refined"]["trans_dual"]
    assert row["n"] == 3 and row["n_visible"] == 2
    assert row["failure_rate_pct"] == pytest.approx(100 / 3)
    assert row["failure_rate_visible_pct"] == 0.0
    assert row["m_rmse_visible_cm"] == pytest.approx(0.5)
