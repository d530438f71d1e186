"""dob_node's logic: pairing, one observer update per joined sample, restarts on gaps."""

from __future__ import annotations

import numpy as np

from cdm_ros.runtime.observer import ObserverRuntime

MS = 1_000_000


class FakeObserver:
    def __init__(self) -> None:
        self.updates, self.resets, self.out = 0, 0, np.arange(13.0)

    def update(self, q, qd, tau, wrench):
        self.updates += 1
        return self.out

    def reset(self) -> None:
        self.resets += 1


def sample(rt: ObserverRuntime, k: int, ft_first: bool = False):
    z7 = np.zeros(7)
    if ft_first:
        assert rt.add_ft(k * MS, np.zeros(6)) == []
        return rt.add_joint_state(k * MS, z7, z7, z7)
    assert rt.add_joint_state(k * MS, z7, z7, z7) == []
    return rt.add_ft(k * MS, np.zeros(6))


def test_one_output_per_joined_sample_with_its_stamp() -> None:
    obs = FakeObserver()
    rt = ObserverRuntime(obs)
    (out,) = sample(rt, 1)
    assert out.stamp_ns == MS and out.restarted and obs.resets == 1
    (out,) = sample(rt, 2, ft_first=True)
    assert out.stamp_ns == 2 * MS and not out.restarted
    np.testing.assert_array_equal(out.wrench, np.arange(13.0))
    assert obs.updates == 2


def test_gap_and_restart_restart_the_observer() -> None:
    obs = FakeObserver()
    rt = ObserverRuntime(obs, gap_s=0.005)
    for k in range(1, 6):
        sample(rt, k)
    (out,) = sample(rt, 10)  # 5 ms step: still contiguous
    assert not out.restarted
    (out,) = sample(rt, 16)  # 6 ms
    assert out.restarted and rt.gaps == 1 and rt.last_gap_ns == 6 * MS
    rt.restart()
    (out,) = sample(rt, 1)
    assert out.restarted and obs.resets == 3


def test_non_finite_estimate_is_never_published() -> None:
    obs = FakeObserver()
    rt = ObserverRuntime(obs)
    obs.out = np.full(13, np.nan)
    assert sample(rt, 1) == []
    obs.out = np.zeros(13)
    (out,) = sample(rt, 2)
    assert out.restarted


def sample_at(rt: ObserverRuntime, stamp_ns: int):
    z7 = np.zeros(7)
    rt.add_joint_state(stamp_ns, z7, z7, z7)
    return rt.add_ft(stamp_ns, np.zeros(6))


def test_a_sample_off_the_1_ms_grid_is_dropped_and_a_late_one_counted() -> None:
    obs = FakeObserver()
    rt = ObserverRuntime(obs, gap_s=0.005)
    assert len(sample_at(rt, 1 * MS)) == 1
    assert sample_at(rt, 1 * MS + 100_000) == []  # 0.1 ms later: not integrated as 1 ms
    assert rt.off_period["spacing_short"] == 1 and obs.updates == 1
    (out,) = sample_at(rt, 2 * MS)  # one period after the last kept sample
    assert not out.restarted
    (out,) = sample_at(rt, 4 * MS)  # 2 ms: a lost sample, integrated, counted
    assert not out.restarted and rt.off_period["spacing_long"] == 1 and obs.updates == 3


def test_with_innovation_each_output_carries_its_samples_innovation() -> None:
    class WithInnovation(FakeObserver):
        def update_with_innovation(self, q, qd, tau, wrench):
            return self.update(q, qd, tau, wrench), np.full(6, 2.0)

    (out,) = sample(ObserverRuntime(WithInnovation(), innovation=True), 1)
    np.testing.assert_array_equal(out.innovation, np.full(6, 2.0))
    (out,) = sample(ObserverRuntime(WithInnovation()), 1)
    assert out.innovation is None


def test_a_non_finite_innovation_is_never_published() -> None:
    class NanInnovation(FakeObserver):
        def update_with_innovation(self, q, qd, tau, wrench):
            return self.update(q, qd, tau, wrench), np.full(6, np.nan)

    obs = NanInnovation()
    assert sample(ObserverRuntime(obs, innovation=True), 1) == [] and obs.resets == 2
