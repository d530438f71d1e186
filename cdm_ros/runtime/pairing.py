"""Pairing samples of several topics by header stamp (e.g. /joint_states + /base_ft).

The simulator (and a driver that reads all sensors in one cycle) stamps the topics of
one sample identically, so the default is an exact match. Drivers whose sensors are
stamped separately can allow a tolerance, which must stay below half the sample period
(0.5 ms at 1 kHz) so each sample has at most one partner.

The joined sample carries the stamp of stream 0 (the reference, e.g. /joint_states).
Samples of a stream that can no longer be joined (a newer sample was joined already)
are dropped and counted in `unpaired`; a sample older than the newest joined one is
rejected as stale.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

from cdm_ros.runtime.validation import InputRejected


@dataclass(frozen=True)
class Joined:
    """One sample of every stream: stamp_ns (stream 0's), values in stream order."""

    stamp_ns: int
    values: tuple[Any, ...]


class StampJoiner:
    """Joins the samples of `n_streams` streams that belong to the same instant.

    tolerance_ns: largest |stamp_j - stamp_0| accepted (0: exact). max_pending: samples
    kept per stream while waiting for partners (older ones are dropped as unpaired).
    Each stream's stamps must be increasing (check them with `StreamClock` first).
    """

    def __init__(self, n_streams: int, tolerance_ns: int = 0, max_pending: int = 2000) -> None:
        if n_streams < 2:
            raise ValueError("need at least two streams to join")
        if tolerance_ns < 0:
            raise ValueError("tolerance must be >= 0")
        self.n_streams, self.tolerance_ns, self.max_pending = n_streams, tolerance_ns, max_pending
        self.pending: list[deque[tuple[int, Any]]] = [deque() for _ in range(n_streams)]
        self.pending_exact: list[dict[int, Any]] = [{} for _ in range(n_streams)]
        self.last_joined_ns: int | None = None
        self.unpaired = 0
        """Samples dropped because their partners never came (count since start)."""

    def reset(self) -> None:
        """Forget pending samples and the stale horizon (e.g. after a source restart)."""
        for p in self.pending:
            p.clear()
        for d in self.pending_exact:
            d.clear()
        self.last_joined_ns = None

    def add(self, stream: int, stamp_ns: int, value: Any) -> list[Joined]:
        """Add a sample; returns the samples this completes (oldest first, usually 0 or 1).

        Raises InputRejected('stale') for a stamp not newer than the last joined one
        (plus the tolerance, for the other streams).
        """
        horizon = self.last_joined_ns
        # A partner within the tolerance of the last joined stamp could only have
        # belonged to that (already joined) sample.
        if horizon is not None and stamp_ns <= horizon + (self.tolerance_ns if stream else 0):
            raise InputRejected(
                "stale", f"stamp {stamp_ns * 1e-9:.6f} s is not newer than the newest "
                f"paired sample ({horizon * 1e-9:.6f} s)")
        if self.tolerance_ns == 0:
            return self._add_exact(stream, stamp_ns, value)
        queue = self.pending[stream]
        queue.append((stamp_ns, value))
        if len(queue) > self.max_pending:
            queue.popleft()
            self.unpaired += 1
        return self._match()

    def _add_exact(self, stream: int, stamp_ns: int, value: Any) -> list[Joined]:
        """Exact stamps: one dict lookup per stream (pending_exact: stamp -> value)."""
        mine = self.pending_exact[stream]
        mine[stamp_ns] = value
        if len(mine) > self.max_pending:
            del mine[next(iter(mine))]
            self.unpaired += 1
        if not all(stamp_ns in p for p in self.pending_exact):
            return []
        values = tuple(p.pop(stamp_ns) for p in self.pending_exact)
        for p in self.pending_exact:  # older samples can no longer be joined
            while p and next(iter(p)) < stamp_ns:
                del p[next(iter(p))]
                self.unpaired += 1
        self.last_joined_ns = stamp_ns
        return [Joined(stamp_ns, values)]

    def _partner(self, stream: int, ref_ns: int) -> int | None:
        """Index in pending[stream] of the sample closest to ref_ns within tolerance."""
        best, best_err = None, self.tolerance_ns + 1
        for i, (stamp, _) in enumerate(self.pending[stream]):
            err = abs(stamp - ref_ns)
            if err < best_err:
                best, best_err = i, err
            elif stamp > ref_ns:
                break
        return best

    def _match(self) -> list[Joined]:
        out: list[Joined] = []
        ref = self.pending[0]
        i = 0
        while i < len(ref):
            ref_ns = ref[i][0]
            partners = [self._partner(s, ref_ns) for s in range(1, self.n_streams)]
            if any(p is None for p in partners):
                i += 1
                continue
            values = [ref[i][1]]
            # Drop everything older than the joined entries (they can't be joined now).
            self.unpaired += i
            for _ in range(i + 1):
                ref.popleft()
            for s, p in zip(range(1, self.n_streams), partners):
                queue = self.pending[s]
                self.unpaired += p
                for _ in range(p):
                    queue.popleft()
                values.append(queue.popleft()[1])
            self.last_joined_ns = ref_ns
            out.append(Joined(ref_ns, tuple(values)))
            i = 0
        return out
