"""The 60 ms observation window of cdm_node: the last T samples of a contiguous stream.

Samples are (stamp, W_ext_hat (13,), q (7,)) joined by stamp from /external_joint_torque,
/external_base_wrench and /joint_states, with the base F/T innovation (6,) from
/base_wrench_innovation where cdm_node joins it too. The window holds T = WINDOW_STEPS consecutive
samples; a step between two stamps larger than `gap_s` (a lost stretch of the stream,
or the DOB restarting) empties it, so a window never spans a gap. The model was
trained on 1 kHz windows, so the stream must be 1 kHz (msg_conventions.md), and
`StampSpacing` says which steps are not: shorter or longer than the sample period by
more than a tolerance (a sample off the 1 kHz grid, a few lost samples, a stream at
another rate), which the window would otherwise take as 1 ms steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdm_ros.constants import N_JOINTS, WINDOW_STEPS
from cdm_ros.observation import Observation
from cdm_ros.robot.contact_wrench import BASE_WRENCH_DIM, WRENCH_DIM
from cdm_ros.runtime.stamps import seconds_to_ns

DEFAULT_GAP_S = 0.005
"""Largest step between consecutive stamps (s) that is not a gap in the stream."""
DEFAULT_SAMPLE_PERIOD_S = 0.001
"""The sensor period (s): the model's windows are 60 samples 1 ms apart."""
DEFAULT_PERIOD_TOLERANCE = 0.25
"""Accepted deviation of a step from the sample period, as a fraction of it: 0.75 to
1.25 ms at 1 kHz. Wide enough for a driver whose stamps jitter by a quarter period,
narrow enough that a lost sample (2 ms), a doubled rate (0.5 ms) or a stamp 0.1 ms
after the previous one falls outside."""

SPACING_SHORT, SPACING_LONG, GAP = "spacing_short", "spacing_long", "gap"
"""`StampSpacing.classify` verdicts (the first two are InputRejected reasons)."""


class StampSpacing:
    """Which steps between consecutive joined stamps the window can take as one period.

    A step (ns) is, in this order: a gap (> gap_s: the existing rule, the window is
    emptied and the stream counted as gapped), `spacing_long` (> period (1 + tolerance):
    samples lost or a slower stream; the window cannot stay contiguous), `spacing_short`
    (< period (1 - tolerance): a sample off the grid or a faster stream), or fine (None).
    """

    def __init__(self, period_s: float = DEFAULT_SAMPLE_PERIOD_S,
                 tolerance: float = DEFAULT_PERIOD_TOLERANCE, gap_s: float = DEFAULT_GAP_S
                 ) -> None:
        if period_s <= 0 or not 0 <= tolerance < 0.5:
            # Below 0.5 a step of half or twice the period is never accepted.
            raise ValueError(f"need sample period > 0 and 0 <= tolerance < 0.5, got "
                             f"{period_s}, {tolerance}")
        self.period_ns = seconds_to_ns(period_s)
        self.min_ns = seconds_to_ns(period_s * (1 - tolerance))
        self.max_ns = seconds_to_ns(period_s * (1 + tolerance))
        self.gap_ns = seconds_to_ns(gap_s)

    def classify(self, step_ns: int) -> str | None:
        """GAP, SPACING_LONG, SPACING_SHORT or None (a step of one period)."""
        if step_ns > self.gap_ns:
            return GAP
        if step_ns > self.max_ns:
            return SPACING_LONG
        if step_ns < self.min_ns:
            return SPACING_SHORT
        return None

    def describe(self, step_ns: int) -> str:
        """Why a step was refused, for the log."""
        return (f"joined samples {step_ns * 1e-6:.3f} ms apart, expected "
                f"{self.period_ns * 1e-6:g} ms (accepted {self.min_ns * 1e-6:g} to "
                f"{self.max_ns * 1e-6:g} ms)")


@dataclass(frozen=True)
class WindowSnapshot:
    """A full window. stamp_ns: its last sample's stamp (the observation time t);
    wrench: (T, 13) W_ext_hat, oldest first [tau_ext N m, F_ext N, T_ext N m], base_link;
    q: (7,) joint angles (rad) at t; first_stamp_ns: the oldest sample's stamp;
    q_first: (7,) joint angles (rad) at the oldest sample; innovation: (6,) [N, N m]
    the base F/T innovation at t, or None (not joined)."""

    stamp_ns: int
    first_stamp_ns: int
    wrench: np.ndarray
    q: np.ndarray
    q_first: np.ndarray
    innovation: np.ndarray | None = None


class SampleWindow:
    """Ring buffer of the last `length` contiguous samples."""

    def __init__(self, length: int = WINDOW_STEPS, gap_s: float = DEFAULT_GAP_S) -> None:
        self.length = length
        self.gap_ns = seconds_to_ns(gap_s)
        self._wrench = np.zeros((length, WRENCH_DIM))
        self._stamps = np.zeros(length, dtype=np.int64)
        self._q = np.zeros((length, N_JOINTS))
        self._innovation = np.full((length, BASE_WRENCH_DIM), np.nan)  # NaN: not joined
        self.count = 0
        """Samples appended since the last reset."""
        self.last_stamp_ns: int | None = None
        self.gaps = 0
        """Gaps seen (each emptied the window)."""

    def reset(self) -> None:
        self.count = 0
        self.last_stamp_ns = None

    def append(self, stamp_ns: int, wrench: np.ndarray, q: np.ndarray,
               innovation: np.ndarray | None = None) -> bool:
        """Add a sample (stamps increasing), with its base F/T innovation (6,) if joined;
        True when a gap emptied the window first.

        A stamp not after the last one is a caller error (validate order first).
        """
        gap = False
        if self.last_stamp_ns is not None:
            step = stamp_ns - self.last_stamp_ns
            if step <= 0:
                raise ValueError(f"stamps must increase ({stamp_ns} after {self.last_stamp_ns})")
            if step > self.gap_ns:
                self.reset()
                self.gaps += 1
                gap = True
        slot = self.count % self.length
        self._wrench[slot] = wrench
        self._stamps[slot] = stamp_ns
        self._q[slot] = q
        self._innovation[slot] = np.nan if innovation is None else innovation
        self.count += 1
        self.last_stamp_ns = stamp_ns
        return gap

    def set_newest_innovation(self, stamp_ns: int, innovation: np.ndarray) -> bool:
        """The base F/T innovation (6,) of the newest sample, if stamp_ns is its stamp;
        whether it was."""
        if self.count == 0 or stamp_ns != self.last_stamp_ns:
            return False
        self._innovation[(self.count - 1) % self.length] = innovation
        return True

    @property
    def ready(self) -> bool:
        """True once `length` contiguous samples are in."""
        return self.count >= self.length

    def snapshot(self) -> WindowSnapshot:
        """The current full window (copies); raises if not `ready`."""
        if not self.ready:
            raise RuntimeError(f"window has {self.count} of {self.length} samples")
        start = self.count % self.length  # the oldest sample's slot
        order = np.r_[start:self.length, 0:start]
        newest = self._innovation[order[-1]]
        return WindowSnapshot(int(self._stamps[order[-1]]), int(self._stamps[order[0]]),
                              self._wrench[order].copy(), self._q[order[-1]].copy(),
                              self._q[order[0]].copy(),
                              None if np.isnan(newest).any() else newest.copy())


def build_observation(window: WindowSnapshot, kin) -> Observation:
    """The model's input for a window: link poses from forward kinematics at q(t).

    kin: a `cdm_ros.robot.kinematics.Kinematics`. Raises ValueError (from Observation)
    on a wrong shape or a non-finite value.
    """
    from cdm_ros.robot.vec import quat_wxyz

    kin.update(window.q)
    pos, rot = kin.link_poses()
    return Observation(window.wrench, window.q, pos, quat_wxyz(rot), window.q_first,
                       window.innovation)
