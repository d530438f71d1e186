"""Counters and latency statistics reported in /diagnostics and the nodes' count files."""

from __future__ import annotations

from collections import Counter

import numpy as np

LATENCY_WINDOW = 4096
"""Inferences kept for the latency percentiles (about 65 s at 62.5 Hz)."""


class LatencyStats:
    """Last, p50, p99 and max of the most recent `window` durations (ms)."""

    def __init__(self, window: int = LATENCY_WINDOW) -> None:
        self._values = np.zeros(window)
        self.count = 0
        self.last_ms = float("nan")

    def add(self, ms: float) -> None:
        self._values[self.count % len(self._values)] = ms
        self.count += 1
        self.last_ms = float(ms)

    def _recent(self) -> np.ndarray:
        return self._values[:min(self.count, len(self._values))]

    def percentile(self, p: float) -> float:
        recent = self._recent()
        return float(np.percentile(recent, p)) if len(recent) else float("nan")

    def summary(self) -> dict[str, float]:
        recent = self._recent()
        if not len(recent):
            return {"count": 0, "last_ms": float("nan"), "p50_ms": float("nan"),
                    "p99_ms": float("nan"), "max_ms": float("nan")}
        return {"count": self.count, "last_ms": self.last_ms,
                "p50_ms": float(np.percentile(recent, 50)),
                "p99_ms": float(np.percentile(recent, 99)), "max_ms": float(recent.max())}


class ReasonCounter(Counter):
    """Counts per reason (e.g. rejected inputs by InputRejected.reason)."""

    def total_count(self) -> int:
        return int(sum(self.values()))


class WarningThrottle:
    """At most one warning per `period_s` per key (e.g. per rejection reason), so each
    kind of bad input is reported, a flood of one kind is not. `allow` returns how many
    warnings of that key were suppressed since the last one it allowed, or None."""

    def __init__(self, period_s: float = 2.0) -> None:
        self.period_s = period_s
        self._last: dict[str, float] = {}
        self._suppressed: Counter = Counter()

    def allow(self, key: str, now_s: float) -> int | None:
        last = self._last.get(key)
        if last is not None and now_s - last < self.period_s:
            self._suppressed[key] += 1
            return None
        self._last[key] = now_s
        return self._suppressed.pop(key, 0)
