"""cdm_node's cycle logic with a stand-in engine: skips, no contact, contact, history."""

from __future__ import annotations

import time

import numpy as np

from cdm_ros.constants import WINDOW_STEPS
from cdm_ros.inference.engine import ContactEstimate as Estimate
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.runtime.contact_detection import ContactDetector
from cdm_ros.runtime.inference_runtime import TAU, WRENCH, InferenceRuntime, Q

MS = 1_000_000


class FakeEngine:
    """Records calls; mimics Algorithm 2's history flag."""

    def __init__(self, fail: bool = False) -> None:
        self.steps, self.resets, self.informed, self.fail = 0, 0, False, fail

    def step(self, obs) -> Estimate:
        if self.fail:
            raise RuntimeError("onnx failure")
        assert obs.wrench.shape == (WINDOW_STEPS, 13)
        self.steps += 1
        used, self.informed = self.informed, True
        pts = np.zeros((64, 3))
        return Estimate(pts, 1, 0.1, pts[:1], used, 1.0)

    def reset_history(self) -> None:
        self.resets += 1
        self.informed = False


def feed(rt: InferenceRuntime, start: int, n: int, force: float) -> None:
    for k in range(start, start + n):
        wrench = np.zeros(6)
        wrench[2] = force
        for stream, value in ((TAU, np.zeros(7)), (WRENCH, wrench), (Q, np.zeros(7))):
            rt.add(stream, k * MS, value)


def runtime(engine=None, estimate_onsets: bool = True) -> InferenceRuntime:
    return InferenceRuntime(engine or FakeEngine(), Kinematics(), ContactDetector(1.0, 0.2),
                            estimate_onsets=estimate_onsets)


def test_cycle_kinds_and_history() -> None:
    """By default (estimate_onsets) every contact window is estimated, the first ones
    too."""
    engine = FakeEngine()
    rt = InferenceRuntime(engine, Kinematics(), ContactDetector(1.0, 0.2))
    assert rt.cycle().reason == "no_data"
    feed(rt, 1, 30, 0.0)
    assert rt.cycle().reason == "window_filling"
    feed(rt, 31, 40, 0.0)
    res = rt.cycle()
    assert res.kind == "none" and res.stamp_ns == 70 * MS
    assert rt.cycle().reason == "no_new_sample"
    feed(rt, 71, 10, 15.0)  # contact
    res = rt.cycle()
    assert res.kind == "contact" and res.stamp_ns == 80 * MS and not res.estimate.history_used
    feed(rt, 81, 16, 15.0)
    assert rt.cycle().estimate.history_used  # Algorithm 2: the history is kept
    resets = engine.resets
    feed(rt, 97, 16, 0.0)  # contact ended
    assert rt.cycle().kind == "none" and engine.resets == resets + 1
    feed(rt, 113, 16, 15.0)
    assert not rt.cycle().estimate.history_used  # starts from N(0, I) again
    s = rt.diagnostics()
    assert s["contact_cycles"] == 3 and s["no_contact_cycles"] == 2
    assert s["skipped.no_data"] == 1 and s["skipped.window_filling"] == 1
    assert s["skipped.no_new_sample"] == 1 and s["inference_latency.count"] == 3


def test_onset_windows_report_the_contact_and_wait_for_a_full_window() -> None:
    """A contact that began inside the window: "onset" (no engine call, no history kept)
    until the window's first sample is in contact too; then the estimate (estimate_onsets
    off, for models not trained on onsets)."""
    engine = FakeEngine()
    rt = runtime(engine, estimate_onsets=False)
    feed(rt, 1, 70, 0.0)
    assert rt.cycle().kind == "none"
    for start, end in ((71, 80), (81, 100), (101, 120)):  # contact from sample 71
        feed(rt, start, end - start + 1, 15.0)  # window (last 60 samples) still holds 70
        res = rt.cycle()
        assert res.kind == "onset" and res.stamp_ns == end * MS and res.estimate is None
    assert engine.steps == 0
    feed(rt, 121, 10, 15.0)  # window 71..130: in contact throughout
    res = rt.cycle()
    assert res.kind == "contact" and not res.estimate.history_used and engine.steps == 1
    d = rt.diagnostics()
    assert d["onset_cycles"] == 3 and d["contact_cycles"] == 1 and d["no_contact_cycles"] == 1


def test_gap_empties_the_window_and_resets_the_history() -> None:
    engine = FakeEngine()
    rt = runtime(engine)
    feed(rt, 1, 70, 15.0)
    assert rt.cycle().kind == "contact"
    feed(rt, 100, 10, 15.0)  # 30 ms gap
    resets = engine.resets
    assert rt.cycle().reason == "window_filling" and engine.resets == resets + 1
    assert rt.diagnostics()["stream_gaps"] == 1
    assert rt.pop_gaps() == [(100_000_000, 30_000_000)]  # restarts from stamp 100 ms
    assert rt.pop_gaps() == []
    feed(rt, 110, 60, 15.0)
    res = rt.cycle()
    assert res.kind == "contact" and not res.estimate.history_used


def test_engine_error_and_deadline_accounting() -> None:
    rt = runtime(FakeEngine(fail=True))
    feed(rt, 1, 70, 15.0)
    res = rt.cycle()
    assert res.kind == "skip" and res.reason == "engine_error" and "onnx" in res.detail
    assert rt.record_cycle_time(20.0, 0.016) and not rt.record_cycle_time(5.0, 0.016)
    d = rt.diagnostics()
    assert d["deadline_misses"] == 1 and d["cycle_time.count"] == 2
    assert d["skipped.engine_error"] == 1


def add_sample(rt: InferenceRuntime, stamp_ns: int, force: float = 0.0) -> list:
    """One joined sample at stamp_ns; the spacing refusals `add` returned."""
    wrench = np.zeros(6)
    wrench[2] = force
    refused = []
    for stream, value in ((TAU, np.zeros(7)), (WRENCH, wrench), (Q, np.zeros(7))):
        refused += rt.add(stream, stamp_ns, value)
    return refused


def test_samples_5_ms_apart_never_make_a_window() -> None:
    """Each 5 ms step (not a gap: the gap threshold is 5 ms) is refused: the window
    starts again from every sample, so it never fills and nothing is estimated."""
    engine = FakeEngine()
    rt = runtime(engine)
    assert add_sample(rt, 5 * MS, 15.0) == []  # the first sample has no predecessor
    for k in range(2, 100):
        refused = add_sample(rt, 5 * k * MS, 15.0)
        assert [e.reason for e in refused] == ["spacing_long"]
        assert "5.000 ms apart" in str(refused[0])
    assert rt.cycle().reason == "window_filling" and engine.steps == 0
    assert rt.window.count == 1 and rt.diagnostics()["stream_gaps"] == 0


def test_a_long_step_restarts_the_window_and_the_history() -> None:
    engine = FakeEngine()
    rt = runtime(engine)
    feed(rt, 1, 70, 15.0)
    assert rt.cycle().kind == "contact"
    resets = engine.resets
    assert [e.reason for e in add_sample(rt, 72 * MS, 15.0)] == ["spacing_long"]  # 2 ms
    assert rt.cycle().reason == "window_filling" and engine.resets == resets + 1
    feed(rt, 73, 59, 15.0)  # 72..131: a full window again, from the refused step on
    res = rt.cycle()
    assert res.kind == "contact" and res.stamp_ns == 131 * MS
    assert not res.estimate.history_used


def test_samples_0_1_ms_apart_are_dropped_not_taken_as_1_ms_steps() -> None:
    """Samples closer than 0.75 ms to the last one kept are dropped, not appended as
    1 ms steps; the window goes on from the last sample it kept."""
    rt = runtime()
    feed(rt, 1, 70, 0.0)
    us = 1_000
    for i in range(1, 8):  # 70.1 .. 70.7 ms
        refused = add_sample(rt, 70 * MS + 100 * i * us)
        assert [e.reason for e in refused] == ["spacing_short"]
    assert rt.window.last_stamp_ns == 70 * MS and rt.window.count == 70
    assert add_sample(rt, 71 * MS) == []  # 1 ms after the last kept sample
    res = rt.cycle()
    assert res.kind == "none" and res.stamp_ns == 71 * MS
    snap = rt.window.snapshot()
    assert snap.first_stamp_ns == 12 * MS  # 60 samples, 1 ms apart


def test_source_restarts_are_counted() -> None:
    rt = runtime()
    feed(rt, 1000, 70, 0.0)
    rt.restart()
    assert rt.diagnostics()["source_restarts"] == 1 and rt.window.count == 0
    feed(rt, 1, 70, 0.0)  # stamps from the start again
    assert rt.cycle().kind == "none"
    rt.restart()
    assert rt.diagnostics()["source_restarts"] == 2


class AnytimeEngine(FakeEngine):
    """Takes the runtime's deadline; degraded when it is already past."""

    def __init__(self) -> None:
        super().__init__()
        self.deadlines: list[float | None] = []

    def step(self, obs, deadline_s: float | None = None) -> Estimate:
        from dataclasses import replace

        self.deadlines.append(deadline_s)
        est = super().step(obs)
        return replace(est, degraded=deadline_s is not None and time.perf_counter() > deadline_s)


def test_the_budget_reaches_the_engine_and_cut_cycles_are_counted_as_degraded() -> None:
    engine = AnytimeEngine()
    rt = InferenceRuntime(engine, Kinematics(), ContactDetector(1.0, 0.2), budget_s=0.014)
    feed(rt, 1, WINDOW_STEPS, force=5.0)
    started = time.perf_counter()
    assert rt.cycle(started).kind == "contact"
    assert engine.deadlines == [started + 0.014]
    assert rt.diagnostics()["degraded_cycles"] == 0
    feed(rt, WINDOW_STEPS + 1, 1, force=5.0)
    assert rt.cycle(started - 1.0).kind == "contact"  # a cycle that began 1 s ago
    assert rt.diagnostics()["degraded_cycles"] == 1


def test_without_a_budget_the_engine_is_called_as_before() -> None:
    engine = FakeEngine()  # step(obs) only
    rt = runtime(engine)
    feed(rt, 1, WINDOW_STEPS, force=5.0)
    assert rt.cycle().kind == "contact" and rt.diagnostics()["degraded_cycles"] == 0


def test_joined_samples_fill_the_window_as_the_three_streams_do() -> None:
    """`add_joined` (the DOB in the same process) builds the window that `add` of the
    three streams at the same stamps builds, and refuses the same spacing."""
    rng = np.random.default_rng(0)
    streams, joined = runtime(), runtime()
    for k in range(1, 71):
        q, tau, wrench = rng.normal(size=7), rng.normal(size=7), rng.normal(size=6) * 20
        for stream, value in ((TAU, tau), (WRENCH, wrench), (Q, q)):
            assert streams.add(stream, k * MS, value) == []
        assert joined.add_joined(k * MS, q, tau, wrench) == []
    a, b = streams.window.snapshot(), joined.window.snapshot()
    assert a.stamp_ns == b.stamp_ns == 70 * MS
    np.testing.assert_array_equal(a.wrench, b.wrench)
    np.testing.assert_array_equal(a.q, b.q)
    assert [e.reason for e in joined.add_joined(72 * MS, *np.zeros((2, 7)), np.zeros(6))
            ] == ["spacing_long"]
    assert joined.window.count == 1 and joined.cycle().reason == "window_filling"


def test_an_innovation_joins_its_sample_in_either_order_and_is_optional() -> None:
    """The base F/T innovation of a sample joins it whether it comes before or after
    the sample's three streams; the observation holds the newest sample's, or None
    when that sample has none (a DOB that does not publish it: the window still fills)."""
    seen = []

    class Recording(FakeEngine):
        def step(self, obs) -> Estimate:
            seen.append(obs.base_innovation)
            return super().step(obs)

    rt = InferenceRuntime(Recording(), Kinematics(), ContactDetector(1.0, 0.2))
    feed(rt, 1, WINDOW_STEPS, 20.0)
    assert rt.window.count == WINDOW_STEPS and rt.cycle().kind == "contact"
    assert seen[-1] is None
    rt.add_innovation(WINDOW_STEPS * MS, np.full(6, 1.0))  # after its sample
    rt._last_cycle_stamp = None  # the same newest sample, cycled again
    assert rt.cycle().kind == "contact"
    np.testing.assert_array_equal(seen[-1], np.full(6, 1.0))
    k = WINDOW_STEPS + 1
    rt.add_innovation(k * MS, np.full(6, 2.0))  # before its sample
    feed(rt, k, 1, 20.0)
    assert rt.cycle().kind == "contact"
    np.testing.assert_array_equal(seen[-1], np.full(6, 2.0))
    rt.add_joined((k + 1) * MS, np.zeros(7), np.zeros(7), np.r_[0, 0, 20.0, 0, 0, 0],
                  np.full(6, 3.0))
    assert rt.cycle().kind == "contact"
    np.testing.assert_array_equal(seen[-1], np.full(6, 3.0))
