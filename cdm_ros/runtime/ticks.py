"""Timer ticks -> cycles on a worker thread, with every due cycle accounted for.

cdm_node's ROS timer only wakes an inference thread (`tick()`), which runs the cycle
(`wait()` ... `done()`). A tick is *due cycle*; it ends in exactly one of:
- served: `wait()` returned True for it and the cycle ran (it may have been *late*:
  it arrived while the previous cycle was still running, and ran right after it);
- merged: it arrived while another tick was already waiting to be served, so the two
  became one cycle (the previous cycle overran by more than a period);
- pending: still waiting when the node stopped (at most one).
So `due == served + merged + pending` always holds, which is what the node's tests
check instead of a rate: a rate depends on the machine, this accounting does not.
"""

from __future__ import annotations

import threading


class TickLatch:
    """Thread-safe latch between a periodic timer and the thread that runs the cycles."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._waiting = False
        self._busy = False
        self.due = 0
        self.served = 0
        self.merged = 0
        self.late = 0

    def tick(self) -> None:
        """A period elapsed (timer thread)."""
        with self._cond:
            self.due += 1
            if self._waiting:
                self.merged += 1
            elif self._busy:
                self.late += 1
            self._waiting = True
            self._cond.notify()

    def wait(self, timeout_s: float) -> bool:
        """Worker thread: True when a tick is to be served (then call `done()` after the
        cycle), False on timeout."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._waiting, timeout=timeout_s):
                return False
            self._waiting, self._busy = False, True
            self.served += 1
            return True

    def done(self) -> None:
        """The served cycle finished."""
        with self._cond:
            self._busy = False

    def counts(self) -> dict[str, int]:
        """due_cycles, served_cycles, merged_ticks, late_ticks, pending_ticks."""
        with self._cond:
            return {"due_cycles": self.due, "served_cycles": self.served,
                    "merged_ticks": self.merged, "late_ticks": self.late,
                    "pending_ticks": int(self._waiting)}
