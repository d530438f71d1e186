"""cdm_node's logic without ROS: join the inputs into a window, detect, infer.

Inputs (each validated by the node's readers first) are joined by stamp into samples
(stamp, W_ext_hat (13,), q (7,)) and appended to a `SampleWindow`; the base F/T
innovation (6,) of a sample, an optional input (`add_innovation`), joins it by stamp in
whichever order the two arrive (an observation whose newest sample has none carries
None, and the refinement's `newest_onset` does not act). Every period the node
calls `cycle()`, which returns what to publish:
- "skip" (with a reason; nothing is published): no full window yet, no new sample since
  the last cycle, an invalid observation, or an engine failure;
- "none": no contact in the window (`ContactDetector`): publish state 0 and DELETEALL;
  the history of Algorithm 2 is reset;
- "onset", only with `estimate_onsets=False`: a contact began inside the window (in
  contact at its last sample, not at its first): publish state 1 and DELETEALL, no
  samples, until the window is in contact throughout (one window, 60 ms, plus the
  observer's rise time). For models that never saw such a window (trained on a dataset
  without `--onset-fraction`), which estimate it poorly
  (docs/eval/settings.md#onset-windows). The shipped models are trained on onsets and
  estimate them (default True; README);
- "contact": the engine's estimate (64 samples, n_c, k-means centres).
Consecutive joined samples must be one sample period apart (`StampSpacing`: 1 ms
± 25 % by default): a sample closer to the previous one than that is dropped
(`spacing_short`), a longer step that is not yet a gap empties the window, which refills
from this sample (`spacing_long`); both are returned by `add` as InputRejected for the
node to count and log. The engine's history is also reset when the window is emptied by
a gap, a long step or a source restart (counted: `source_restarts`). Thread-safe:
inputs may arrive on other threads than the cycle's; the engine itself runs outside the
lock and only ever on the cycle's thread.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from cdm_ros.runtime.contact_detection import DEFAULT_DETECTOR, ContactDetector
from cdm_ros.runtime.pairing import StampJoiner
from cdm_ros.runtime.stats import LatencyStats, ReasonCounter
from cdm_ros.runtime.validation import InputRejected
from cdm_ros.runtime.window import (
    DEFAULT_GAP_S,
    DEFAULT_PERIOD_TOLERANCE,
    DEFAULT_SAMPLE_PERIOD_S,
    SPACING_LONG,
    SPACING_SHORT,
    SampleWindow,
    StampSpacing,
    WindowSnapshot,
    build_observation,
)

Q, TAU, WRENCH = 0, 1, 2
"""Stream indices: /joint_states (reference stamp), /external_joint_torque,
/external_base_wrench."""
PENDING_INNOVATIONS = 64
"""Innovations kept while their sample has not joined yet (64 ms at 1 kHz)."""

SKIP_REASONS = ("no_data", "window_filling", "no_new_sample", "invalid_observation",
                "engine_error")


class Engine(Protocol):
    """What cdm_node needs of `cdm_ros.inference.engine.CDMEngine`."""

    def step(self, obs: Any, deadline_s: float | None = None) -> Any: ...
    def reset_history(self) -> None: ...


@dataclass
class CycleResult:
    """kind: "skip", "none", "onset" or "contact"; stamp_ns: the observation time (the
    window's last sample) for all but "skip"; reason for "skip"; estimate for "contact" (a
    ContactEstimate: samples_base (64, 3) m, n_contacts, p_dual, centers_base (n_c, 3)
    m, history_used, latency_ms); inputs for "contact": (q (7,) rad, W_ext_hat (13,):
    tau_ext N m then the base wrench N, N m) at stamp_ns, what the estimate came from."""

    kind: str
    stamp_ns: int | None = None
    reason: str | None = None
    detail: str = ""
    estimate: Any = None
    inputs: tuple[np.ndarray, np.ndarray] | None = None


@dataclass
class InferenceStats:
    cycles: int = 0
    contact_cycles: int = 0
    no_contact_cycles: int = 0
    onset_cycles: int = 0
    skipped: ReasonCounter = field(default_factory=ReasonCounter)
    history_resets: int = 0
    gaps: int = 0
    source_restarts: int = 0
    """Sources restarted (stamps jumped back by more than the restart threshold)."""
    latency: LatencyStats = field(default_factory=LatencyStats)
    """Engine step time (ms): Algorithm 2 for one window."""
    cycle_time: LatencyStats = field(default_factory=LatencyStats)
    """Whole cycle (ms): window, observation, engine and publishing."""
    deadline_misses: int = 0
    degraded: int = 0
    """Contact cycles whose refinement the time budget cut short (`budget_s`)."""
    dual: int = 0


class InferenceRuntime:
    """Window + contact detection + engine; see the module docstring.

    kin: a Kinematics (link poses for the observation); tolerance_ns: stamp pairing
    tolerance; gap_s: a larger step between samples is a gap; estimate_onsets: run the
    engine on onset windows too (module docstring); period_s, period_tolerance: the
    sample period (s) and the accepted deviation of a step from it (fraction);
    budget_s: the time a cycle may take from its start to the engine's answer (None: no
    limit); the engine's anytime part (the refinement) stops iterating at it and the
    cycle counts as degraded.
    """

    def __init__(self, engine: Engine, kin, detector: ContactDetector = DEFAULT_DETECTOR,
                 tolerance_ns: int = 0, gap_s: float = DEFAULT_GAP_S,
                 estimate_onsets: bool = True, period_s: float = DEFAULT_SAMPLE_PERIOD_S,
                 period_tolerance: float = DEFAULT_PERIOD_TOLERANCE,
                 budget_s: float | None = None) -> None:
        self.engine, self.kin, self.detector = engine, kin, detector
        self.budget_s = budget_s
        self.estimate_onsets = estimate_onsets
        self.joiner = StampJoiner(3, tolerance_ns)
        self._innovations: dict[int, np.ndarray] = {}  # by stamp, their sample not yet in
        self.window = SampleWindow(gap_s=gap_s)
        self.spacing = StampSpacing(period_s, period_tolerance, gap_s)
        self.stats = InferenceStats()
        self._lock = threading.Lock()
        self._last_cycle_stamp: int | None = None
        self._history_dirty = False  # the engine holds history that a gap invalidated
        self._in_contact = False
        self._gaps: list[tuple[int, int]] = []  # (stamp_ns, step_ns) not yet popped

    # --- inputs (any thread) --------------------------------------------------------
    def add(self, stream: int, stamp_ns: int, value: np.ndarray) -> list[InputRejected]:
        """One validated sample of stream Q (q (7,) rad), TAU (tau_ext (7,) N m) or
        WRENCH ([F_ext, T_ext] (6,) N, N m); raises InputRejected('stale').

        Returns the joined samples it completed that were refused for their spacing
        (reasons `spacing_short`, `spacing_long`; see the module docstring), usually
        none; the caller counts and reports them.
        """
        refused = []
        with self._lock:
            for joined in self.joiner.add(stream, stamp_ns, value):
                err = self._append(joined.stamp_ns, *joined.values)
                if err is not None:
                    refused.append(err)
        return refused

    def add_innovation(self, stamp_ns: int, innovation: np.ndarray) -> None:
        """The validated base F/T innovation (6,) [N, N m] of the sample stamped
        stamp_ns: to that sample if it is the window's newest, else kept for it (the
        PENDING_INNOVATIONS latest; an older sample's is of no use)."""
        with self._lock:
            if not self.window.set_newest_innovation(stamp_ns, innovation):
                self._innovations[stamp_ns] = np.asarray(innovation, dtype=float)
                while len(self._innovations) > PENDING_INNOVATIONS:
                    del self._innovations[next(iter(self._innovations))]

    def add_joined(self, stamp_ns: int, q: np.ndarray, tau: np.ndarray, wrench: np.ndarray,
                   innovation: np.ndarray | None = None) -> list[InputRejected]:
        """One sample already joined (q (7,) rad, tau_ext (7,) N m, [F_ext, T_ext] (6,)
        N, N m, the base F/T innovation (6,) or None, one stamp), validated: what the
        DOB hands over in the same process (`nodes.composed_node`). Returns the spacing
        refusal, if any, as `add`."""
        with self._lock:
            err = self._append(stamp_ns, q, tau, wrench, innovation)
        return [] if err is None else [err]

    def _append(self, stamp_ns: int, q: np.ndarray, tau: np.ndarray, wrench: np.ndarray,
                innovation: np.ndarray | None = None) -> InputRejected | None:
        """Put one joined sample in the window (lock held); the spacing refusal, if any."""
        last = self.window.last_stamp_ns
        verdict = None if last is None else self.spacing.classify(stamp_ns - last)
        err = None
        if verdict in (SPACING_SHORT, SPACING_LONG):
            err = InputRejected(verdict, self.spacing.describe(stamp_ns - last))
        if verdict == SPACING_SHORT:
            return err  # off the grid: dropped, the window goes on from the previous one
        if verdict == SPACING_LONG:
            # The window would span missing samples as if they were 1 ms steps: start a
            # new one from this sample, and the history with it (as after a gap).
            self.window.reset()
            self._history_dirty = True
        if innovation is None:
            innovation = self._innovations.pop(stamp_ns, None)
        if self.window.append(stamp_ns, np.concatenate([tau, wrench]), q, innovation):
            self.stats.gaps += 1
            self._history_dirty = True
            self._gaps.append((stamp_ns, stamp_ns - last))
        return err

    def pop_gaps(self) -> list[tuple[int, int]]:
        """The gaps that emptied the window since the last call, oldest first: (stamp_ns
        of the sample the window starts again from, step_ns from the previous sample)."""
        with self._lock:
            gaps, self._gaps = self._gaps, []
        return gaps

    def restart(self) -> None:
        """A source restarted (its stamps jumped back): forget all samples."""
        with self._lock:
            self.joiner.reset()
            self.window.reset()
            self._last_cycle_stamp = None
            self._history_dirty = True
            self.stats.source_restarts += 1

    # --- the periodic cycle (one thread) ----------------------------------------------
    def _snapshot(self) -> tuple[WindowSnapshot | None, str | None, bool]:
        with self._lock:
            dirty, self._history_dirty = self._history_dirty, False
            if self.window.last_stamp_ns is None and self._last_cycle_stamp is None:
                return None, "no_data", dirty
            if not self.window.ready:
                return None, "window_filling", dirty
            if self.window.last_stamp_ns == self._last_cycle_stamp:
                return None, "no_new_sample", dirty
            snap = self.window.snapshot()
            self._last_cycle_stamp = snap.stamp_ns
            return snap, None, dirty

    def _reset_history(self) -> None:
        self.engine.reset_history()
        self.stats.history_resets += 1

    def cycle(self, started: float | None = None) -> CycleResult:
        """One period's work; the result says what the node publishes. started: the
        cycle's `time.perf_counter()` start, from which `budget_s` counts (default: now)."""
        started = time.perf_counter() if started is None else started
        self.stats.cycles += 1
        snap, reason, dirty = self._snapshot()
        if dirty:
            self._reset_history()
            self._in_contact = False
        if snap is None:
            self.stats.skipped[reason] += 1
            return CycleResult("skip", reason=reason)
        if not np.all(np.isfinite(snap.wrench)) or not np.all(np.isfinite(snap.q)):
            self.stats.skipped["invalid_observation"] += 1
            return CycleResult("skip", reason="invalid_observation", detail="NaN/Inf")
        if not self.detector.in_contact(snap.wrench):
            if self._in_contact:
                self._reset_history()
            self._in_contact = False
            self.stats.no_contact_cycles += 1
            return CycleResult("none", stamp_ns=snap.stamp_ns)
        self._in_contact = True
        if not self.estimate_onsets and not self.detector.in_contact(snap.wrench[0]):
            self.stats.onset_cycles += 1
            return CycleResult("onset", stamp_ns=snap.stamp_ns)
        try:
            obs = build_observation(snap, self.kin)
        except ValueError as err:
            self.stats.skipped["invalid_observation"] += 1
            return CycleResult("skip", reason="invalid_observation", detail=str(err))
        t0 = time.perf_counter()
        deadline = None if self.budget_s is None else started + self.budget_s
        try:
            estimate = (self.engine.step(obs) if deadline is None
                        else self.engine.step(obs, deadline_s=deadline))
        except Exception as err:  # onnxruntime raises its own types; keep running
            self.stats.skipped["engine_error"] += 1
            return CycleResult("skip", reason="engine_error", detail=repr(err))
        self.stats.latency.add((time.perf_counter() - t0) * 1e3)
        self.stats.contact_cycles += 1
        self.stats.degraded += int(bool(getattr(estimate, "degraded", False)))
        self.stats.dual += int(estimate.n_contacts == 2)
        return CycleResult("contact", stamp_ns=snap.stamp_ns, estimate=estimate,
                           inputs=(np.array(snap.q, dtype=float),
                                   np.array(snap.wrench[-1], dtype=float)))

    def record_cycle_time(self, ms: float, period_s: float) -> bool:
        """Account a finished cycle (work + publishing); True if it missed the deadline."""
        self.stats.cycle_time.add(ms)
        missed = ms > period_s * 1e3
        self.stats.deadline_misses += int(missed)
        return missed

    def diagnostics(self) -> dict[str, Any]:
        """Key -> value for /diagnostics and the count file."""
        s = self.stats
        out: dict[str, Any] = {
            "cycles": s.cycles, "contact_cycles": s.contact_cycles,
            "no_contact_cycles": s.no_contact_cycles, "onset_cycles": s.onset_cycles,
            "dual_cycles": s.dual,
            "skipped_cycles": s.skipped.total_count(), "deadline_misses": s.deadline_misses,
            "degraded_cycles": s.degraded,
            "history_resets": s.history_resets, "stream_gaps": s.gaps,
            "unpaired_inputs": self.joiner.unpaired, "source_restarts": s.source_restarts}
        for reason in SKIP_REASONS:
            out[f"skipped.{reason}"] = s.skipped.get(reason, 0)
        for key, value in s.latency.summary().items():
            out[f"inference_latency.{key}"] = value
        for key, value in s.cycle_time.summary().items():
            out[f"cycle_time.{key}"] = value
        return out
