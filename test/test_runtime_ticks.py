"""TickLatch: every due cycle is served, merged or pending, whatever the threads do."""

from __future__ import annotations

import threading

from cdm_ros.runtime.ticks import TickLatch


def invariant_holds(c: dict[str, int]) -> bool:
    return c["due_cycles"] == c["served_cycles"] + c["merged_ticks"] + c["pending_ticks"]


def test_a_tick_served_before_the_next_is_neither_late_nor_merged() -> None:
    latch = TickLatch()
    for _ in range(3):
        latch.tick()
        assert latch.wait(0.0)
        latch.done()
    assert latch.counts() == {"due_cycles": 3, "served_cycles": 3, "merged_ticks": 0,
                              "late_ticks": 0, "pending_ticks": 0}


def test_a_tick_during_a_cycle_is_late_and_a_third_is_merged() -> None:
    latch = TickLatch()
    latch.tick()
    assert latch.wait(0.0)  # cycle 1 runs
    latch.tick()            # late: served after cycle 1
    latch.tick()            # merged with the waiting one
    latch.done()
    assert latch.wait(0.0)
    latch.done()
    c = latch.counts()
    assert (c["served_cycles"], c["late_ticks"], c["merged_ticks"]) == (2, 1, 1)
    assert invariant_holds(c)


def test_wait_times_out_without_a_tick_and_a_tick_left_at_the_end_is_pending() -> None:
    latch = TickLatch()
    assert not latch.wait(0.01)
    latch.tick()
    c = latch.counts()
    assert c["pending_ticks"] == 1 and c["served_cycles"] == 0 and invariant_holds(c)


def test_accounting_holds_with_a_worker_slower_than_the_timer() -> None:
    latch = TickLatch()
    stop = threading.Event()
    slow = threading.Event()  # never set: wait() on it is a fixed pause

    def worker() -> None:
        while not stop.is_set():
            if latch.wait(0.01):
                slow.wait(0.002)
                latch.done()

    thread = threading.Thread(target=worker)
    thread.start()
    for _ in range(2000):
        latch.tick()
        if _ % 50 == 0:
            slow.wait(0.003)
    stop.set()
    thread.join()
    c = latch.counts()
    assert c["due_cycles"] == 2000
    assert c["merged_ticks"] > 0 and c["served_cycles"] > 0
    assert invariant_holds(c)
