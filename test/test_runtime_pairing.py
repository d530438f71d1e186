"""Pairing of samples of several topics by stamp (exact and with a tolerance)."""

from __future__ import annotations

import pytest

from cdm_ros.runtime.pairing import StampJoiner
from cdm_ros.runtime.validation import InputRejected

MS = 1_000_000


def test_exact_join_in_any_arrival_order() -> None:
    j = StampJoiner(3)
    assert j.add(0, 1 * MS, "q1") == []
    assert j.add(2, 1 * MS, "w1") == []
    (out,) = j.add(1, 1 * MS, "t1")
    assert out.stamp_ns == MS and out.values == ("q1", "t1", "w1")
    assert j.add(1, 2 * MS, "t2") == [] and j.add(0, 2 * MS, "q2") == []
    assert j.add(2, 2 * MS, "w2")[0].values == ("q2", "t2", "w2")
    assert j.unpaired == 0


def test_lost_partner_is_dropped_and_late_sample_is_stale() -> None:
    j = StampJoiner(2)
    j.add(0, 1 * MS, "a1")  # its /base_ft partner never comes
    j.add(0, 2 * MS, "a2")
    assert j.add(1, 2 * MS, "b2")[0].values == ("a2", "b2")
    assert j.unpaired == 1 and not j.pending_exact[0]
    with pytest.raises(InputRejected) as info:
        j.add(1, 1 * MS, "b1")
    assert info.value.reason == "stale"
    j.reset()
    assert j.add(1, 1 * MS, "b1") == []  # accepted again after a reset


def test_pending_is_bounded() -> None:
    j = StampJoiner(2, max_pending=5)
    for k in range(1, 11):
        j.add(0, k * MS, k)
    assert len(j.pending_exact[0]) == 5 and j.unpaired == 5
    assert j.add(1, 10 * MS, "x")[0].values == (10, "x")


def test_tolerance_join_takes_the_reference_stamp() -> None:
    j = StampJoiner(2, tolerance_ns=200_000)
    assert j.add(1, 1 * MS + 150_000, "ft1") == []
    (out,) = j.add(0, 1 * MS, "js1")
    assert out.stamp_ns == 1 * MS and out.values == ("js1", "ft1")
    assert j.add(0, 2 * MS, "js2") == []
    assert j.add(1, 2 * MS + 300_000, "ft_far") == []  # outside the tolerance
    assert j.add(1, 3 * MS - 100_000, "ft3") == []
    assert j.add(0, 3 * MS, "js3")[0].values == ("js3", "ft3")
    assert j.unpaired == 2  # js2 and ft_far
    with pytest.raises(ValueError):
        StampJoiner(1)
