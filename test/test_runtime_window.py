"""The observation window: contiguity, gaps, order, stamp spacing, and the observation it
builds."""

from __future__ import annotations

import numpy as np
import pytest

from cdm_ros.constants import WINDOW_STEPS
from cdm_ros.observation import Observation
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.runtime.window import (
    GAP,
    SPACING_LONG,
    SPACING_SHORT,
    SampleWindow,
    StampSpacing,
    build_observation,
)

MS = 1_000_000


def fill(window: SampleWindow, start: int, n: int) -> None:
    for k in range(start, start + n):
        window.append(k * MS, np.full(13, float(k)), np.full(7, 0.01 * k))


def test_window_keeps_the_last_T_samples_oldest_first() -> None:
    w = SampleWindow()
    fill(w, 1, WINDOW_STEPS - 1)
    assert not w.ready
    with pytest.raises(RuntimeError):
        w.snapshot()
    fill(w, WINDOW_STEPS, 25)
    snap = w.snapshot()
    last = WINDOW_STEPS + 24
    assert snap.stamp_ns == last * MS
    assert snap.first_stamp_ns == (last - WINDOW_STEPS + 1) * MS
    np.testing.assert_array_equal(snap.wrench[:, 0], np.arange(last - WINDOW_STEPS + 1, last + 1))
    np.testing.assert_allclose(snap.q, 0.01 * last)
    np.testing.assert_allclose(snap.q_first, 0.01 * (last - WINDOW_STEPS + 1))


def test_gap_empties_the_window() -> None:
    w = SampleWindow(gap_s=0.005)
    fill(w, 1, WINDOW_STEPS)
    assert w.ready
    assert w.append((WINDOW_STEPS + 5) * MS, np.zeros(13), np.zeros(7)) is False  # 5 ms: ok
    assert w.append((WINDOW_STEPS + 11) * MS, np.zeros(13), np.zeros(7)) is True  # 6 ms
    assert w.gaps == 1 and w.count == 1 and not w.ready
    with pytest.raises(ValueError):
        w.append((WINDOW_STEPS + 11) * MS, np.zeros(13), np.zeros(7))


def test_build_observation_uses_forward_kinematics_at_the_last_q() -> None:
    w = SampleWindow()
    fill(w, 1, WINDOW_STEPS)
    kin = Kinematics()
    obs = build_observation(w.snapshot(), kin)
    assert isinstance(obs, Observation)
    assert obs.wrench.shape == (WINDOW_STEPS, 13) and obs.link_quat.shape == (7, 4)
    kin.update(np.full(7, 0.01 * WINDOW_STEPS))
    np.testing.assert_allclose(obs.link_pos, kin.link_poses()[0], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(obs.link_quat, axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(obs.q_first, 0.01, atol=1e-7)  # the oldest sample's q


def test_stamp_spacing_verdicts() -> None:
    """1 ms +-25 %: 0.1 ms (off the grid) is short, 2 ms (a lost sample) and 5 ms (the
    old gap threshold, accepted silently before) are long, beyond 5 ms a gap."""
    s = StampSpacing(0.001, 0.25, gap_s=0.005)
    us = 1_000
    for step_us, verdict in ((1000, None), (750, None), (1250, None), (100, SPACING_SHORT),
                             (500, SPACING_SHORT), (749, SPACING_SHORT),
                             (1251, SPACING_LONG), (2000, SPACING_LONG),
                             (5000, SPACING_LONG), (5001, GAP), (30_000, GAP)):
        assert s.classify(step_us * us) == verdict, step_us
    assert "0.100 ms apart, expected 1 ms (accepted 0.75 to 1.25 ms)" in s.describe(100 * us)
    for period, tolerance in ((0.0, 0.25), (0.001, 0.5), (0.001, -0.1)):
        with pytest.raises(ValueError):
            StampSpacing(period, tolerance)


def test_an_observation_refuses_a_first_q_of_the_wrong_shape_or_not_finite() -> None:
    w = SampleWindow()
    fill(w, 1, WINDOW_STEPS)
    obs = build_observation(w.snapshot(), Kinematics())
    for bad in (np.zeros(6), np.full(7, np.nan)):
        with pytest.raises(ValueError, match="q_first"):
            Observation(obs.wrench, obs.q, obs.link_pos, obs.link_quat, bad)
    assert Observation(obs.wrench, obs.q, obs.link_pos, obs.link_quat).q_first is None


def test_the_snapshot_holds_the_newest_samples_innovation_or_none() -> None:
    w = SampleWindow()
    for k in range(1, WINDOW_STEPS + 1):
        w.append(k * MS, np.zeros(13), np.zeros(7), np.full(6, float(k)))
    np.testing.assert_array_equal(w.snapshot().innovation, np.full(6, float(WINDOW_STEPS)))
    w.append((WINDOW_STEPS + 1) * MS, np.zeros(13), np.zeros(7))
    assert w.snapshot().innovation is None
    obs = build_observation(w.snapshot(), Kinematics())
    assert obs.base_innovation is None
    with pytest.raises(ValueError, match="base_innovation"):
        Observation(obs.wrench, obs.q, obs.link_pos, obs.link_quat, None, np.zeros(5))
