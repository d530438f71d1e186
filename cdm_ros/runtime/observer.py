"""dob_node's logic without ROS: pair the sensor streams, run the DOB, watch for gaps.

Samples of /joint_states (q, qd, tau_joint) and /base_ft (wrench_mount) are joined by
stamp (exact by default). Each joined sample runs one `DisturbanceObserver.update`; its
W_ext_hat (13,) is returned with the joint states' stamp. The observer is restarted
(`reset`, the next sample starts it from zero) when:
- the step from the previous joined stamp exceeds `gap_s` (samples were lost: the
  observer's integral would be wrong), or
- a source restarted (its stamps jumped back in time, see `StreamClock`).
The observer integrates with the nominal period `dt`, so the stream must arrive at
1/dt (1 kHz). Each step is checked (`window.StampSpacing`, period and tolerance as
cdm_node's): a step shorter than the period less the tolerance (a sample off the grid,
a faster stream: it would be integrated as a whole period) is dropped and counted
(`spacing_short`); a longer one up to `gap_s` (a lost sample, jitter) is integrated as
before and counted (`spacing_long`): restarting the observer for one lost sample would
cost a 50 ms transient, integrating 2 ms as 1 ms a small lag.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from cdm_ros.runtime.pairing import StampJoiner
from cdm_ros.runtime.window import (
    DEFAULT_GAP_S,
    DEFAULT_PERIOD_TOLERANCE,
    DEFAULT_SAMPLE_PERIOD_S,
    GAP,
    SPACING_SHORT,
    StampSpacing,
)

JOINTS, FT = 0, 1
"""Stream indices: /joint_states (reference stamp) and /base_ft."""


@dataclass(frozen=True)
class ObserverOutput:
    """stamp_ns: the input sample's stamp; wrench: (13,) W_ext_hat = [tau_ext (7) N m,
    F_ext (3) N, T_ext (3) N m about the base origin], base_link; restarted: the
    observer was (re)started at this sample (after a gap, a restart or at the start);
    q: (7,) rad, the joint positions of the sample (what cdm_node joins the estimate
    with when it runs in the same process: `nodes.composed_node`); innovation: (6,)
    [N, N m] the sample's base F/T innovation (`cdm_ros.estimation.innovation`), or
    None when the runtime does not compute it."""

    stamp_ns: int
    wrench: np.ndarray
    restarted: bool
    q: np.ndarray
    innovation: np.ndarray | None = None


class ObserverRuntime:
    """Joiner + observer + gap rule (module docstring). `observer` is a
    `cdm_ros.estimation.dob.DisturbanceObserver` (or anything with update/reset, and
    update_with_innovation for `innovation`); innovation: each output carries its
    sample's base F/T innovation."""

    def __init__(self, observer, tolerance_ns: int = 0, gap_s: float = DEFAULT_GAP_S,
                 period_s: float = DEFAULT_SAMPLE_PERIOD_S,
                 period_tolerance: float = DEFAULT_PERIOD_TOLERANCE,
                 innovation: bool = False) -> None:
        self.observer = observer
        self.innovation = innovation
        self.joiner = StampJoiner(2, tolerance_ns)
        self.gap_ns = round(gap_s * 1e9)
        self.spacing = StampSpacing(period_s, period_tolerance, gap_s)
        self.off_period: Counter = Counter()
        """Joined samples by spacing verdict: spacing_short (dropped), spacing_long."""
        self.last_stamp_ns: int | None = None
        self.resets = 0
        self.gaps = 0
        self.last_gap_ns = 0

    def restart(self) -> None:
        """A source restarted: drop pending samples; the next joined one restarts the DOB."""
        self.joiner.reset()
        self.last_stamp_ns = None

    def add_joint_state(self, stamp_ns: int, q: np.ndarray, qd: np.ndarray,
                        tau_joint: np.ndarray) -> list[ObserverOutput]:
        """q (7,) rad, qd (7,) rad/s, measured link-side joint torques (7,) N m."""
        return self._run(self.joiner.add(JOINTS, stamp_ns, (q, qd, tau_joint)))

    def add_ft(self, stamp_ns: int, wrench_mount: np.ndarray) -> list[ObserverOutput]:
        """wrench_mount (6,) [N, N m]: the wrench the mount exerts on base_link, at the
        base origin, base_link axes."""
        return self._run(self.joiner.add(FT, stamp_ns, wrench_mount))

    def _run(self, joined) -> list[ObserverOutput]:
        out = []
        for sample in joined:
            (q, qd, tau), wrench_mount = sample.values
            restarted = self.last_stamp_ns is None
            verdict = None if restarted else self.spacing.classify(
                sample.stamp_ns - self.last_stamp_ns)
            if verdict == SPACING_SHORT:
                self.off_period[verdict] += 1
                continue  # integrated as a whole period it would be wrong: drop it
            if verdict == GAP:
                self.gaps += 1
                self.last_gap_ns = sample.stamp_ns - self.last_stamp_ns
                restarted = True
            elif verdict is not None:
                self.off_period[verdict] += 1
            if restarted:
                self.observer.reset()
                self.resets += 1
            self.last_stamp_ns = sample.stamp_ns
            nu = None
            if self.innovation:
                w, nu = self.observer.update_with_innovation(q, qd, tau, wrench_mount)
            else:
                w = self.observer.update(q, qd, tau, wrench_mount)
            w = np.asarray(w, dtype=float)
            if not (np.all(np.isfinite(w)) and (nu is None or np.all(np.isfinite(nu)))):
                self.observer.reset()  # never publish garbage; start over
                self.last_stamp_ns = None
                continue
            out.append(ObserverOutput(sample.stamp_ns, w, restarted, q, nu))
        return out
