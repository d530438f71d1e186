"""Input stall watchdog and diagnostics levels, without ROS.

`InputWatchdog` is robot_localization's sensor timeout for a node's input streams: the
node `feed`s it the receive time of every valid message, and each /diagnostics report
asks it how old each stream's newest message is. A stream silent for longer than
`timeout_s` makes the report WARN, for longer than `stale_s` STALE (DiagnosticStatus
level 3), with a message naming the silent streams; a stream that never delivered
anything counts as silent since the watchdog started, so a node that has received
nothing is never OK. Each stall (a stream that had delivered going silent for longer
than `timeout_s`) is counted once in `stalls`, also a short one that ended between two
reports, and such a report is WARN.

`GrowthCheck` turns loss counters (stream gaps, unpaired inputs, source restarts) into
a level: WARN, saying which grew and by how much, in a report after they grew.

Times are seconds of one monotonic clock chosen by the caller (the nodes use
`time.monotonic()`: receive time on the wall clock, unaffected by the stamps or by a
simulated clock); the tests pass explicit times. Not thread-safe: feed and report from
one thread (the nodes' executor thread).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

OK, WARN, ERROR, STALE = 0, 1, 2, 3
"""diagnostic_msgs/DiagnosticStatus levels."""

DEFAULT_INPUT_TIMEOUT_S = 0.1
"""A stream silent for longer (s) makes the report WARN: 100 samples at 1 kHz, six of
cdm_node's 16 ms cycles without a new window."""
DEFAULT_STALE_TIMEOUT_S = 1.0
"""A stream silent for longer (s) makes the report STALE: the input is gone, not late
(one diagnostics period: a stall that outlasts a report is STALE by the next one)."""


@dataclass(frozen=True)
class WatchdogReport:
    """level: OK, WARN or STALE; message ('' when OK); silent: the streams without a
    message for longer than the timeout (or ever), in the order given; ages_s: seconds
    since each stream's newest message (None: never); stalls: count since start."""

    level: int
    message: str
    silent: tuple[str, ...]
    ages_s: dict[str, float | None]
    stalls: int


class InputWatchdog:
    """Age of each input stream's newest valid message; see the module docstring.

    streams: their names (the nodes use the topic names); timeout_s, stale_s: the WARN
    and STALE ages (s), 0 < timeout_s <= stale_s; start_s: now, on the caller's clock.
    """

    def __init__(self, streams: Sequence[str], timeout_s: float = DEFAULT_INPUT_TIMEOUT_S,
                 stale_s: float = DEFAULT_STALE_TIMEOUT_S, start_s: float = 0.0) -> None:
        if not 0 < timeout_s <= stale_s:
            raise ValueError(f"need 0 < timeout_s <= stale_s, got {timeout_s}, {stale_s}")
        self.streams = tuple(streams)
        self.timeout_s, self.stale_s, self.start_s = timeout_s, stale_s, start_s
        self._last: dict[str, float | None] = dict.fromkeys(self.streams)
        self._stalled: set[str] = set()  # silent streams whose stall is counted already
        self.stalls = 0
        self._reported_stalls = 0

    def feed(self, stream: str, now_s: float) -> None:
        """A valid message of `stream` arrived at now_s."""
        last = self._last[stream]
        if (stream not in self._stalled and last is not None
                and now_s - last > self.timeout_s):
            self.stalls += 1  # a stall that ended before any report saw it
        self._stalled.discard(stream)
        self._last[stream] = now_s

    def _age(self, stream: str, now_s: float) -> float:
        last = self._last[stream]
        return now_s - (self.start_s if last is None else last)

    def level_at(self, now_s: float) -> int:
        """The level a report at now_s would have from the ages alone (no side effects:
        cheap enough for every cycle, to report a stall as soon as it begins)."""
        oldest = max((self._age(s, now_s) for s in self.streams), default=0.0)
        never = any(last is None for last in self._last.values())
        return _level(oldest, self.timeout_s, self.stale_s, never)

    def report(self, now_s: float) -> WatchdogReport:
        """The state at now_s for a /diagnostics report; counts the stalls it sees
        begin, and is WARN when stalls were counted since the previous report."""
        silent = [s for s in self.streams
                  if self._last[s] is None or self._age(s, now_s) > self.timeout_s]
        for s in silent:
            if self._last[s] is not None and s not in self._stalled:
                self._stalled.add(s)
                self.stalls += 1
        new_stalls = self.stalls - self._reported_stalls
        self._reported_stalls = self.stalls
        level = self.level_at(now_s)
        parts = [self._describe(s, now_s) for s in silent]
        if new_stalls and not silent:
            parts.append(f"{new_stalls} input stall(s) since the last report, ended")
            level = max(level, WARN)
        ages = {s: (None if self._last[s] is None else now_s - self._last[s])
                for s in self.streams}
        return WatchdogReport(level, "; ".join(parts), tuple(silent), ages, self.stalls)

    def _describe(self, stream: str, now_s: float) -> str:
        age = self._age(stream, now_s)
        if self._last[stream] is None:
            return f"no input yet on {stream} ({age:.1f} s since start)"
        return (f"no input on {stream} for {age:.2f} s (input_timeout_s "
                f"{self.timeout_s:g})")


def _level(age_s: float, timeout_s: float, stale_s: float, never: bool) -> int:
    if age_s > stale_s:
        return STALE
    if age_s > timeout_s or never:
        return WARN
    return OK


class GrowthCheck:
    """WARN when counters grew since the previous report (loss is a diagnostic, not only
    a number to compare by hand).

    what: counter key -> how the message names one of it, e.g. {"stream_gaps": "stream
    gap"}; the counters are those of the node's diagnostics (counts since start).
    """

    def __init__(self, what: Mapping[str, str]) -> None:
        self.what = dict(what)
        self._last: dict[str, int] = dict.fromkeys(self.what, 0)

    def report(self, counts: Mapping[str, int]) -> tuple[int, str]:
        """(WARN, "3 stream gap(s), 12 unpaired input(s) since the last report") when a
        counter grew since the previous call, else (OK, "")."""
        grown = []
        for key, name in self.what.items():
            new = int(counts[key]) - self._last[key]
            self._last[key] = int(counts[key])
            if new > 0:
                grown.append(f"{new} {name}(s)")
        if not grown:
            return OK, ""
        return WARN, ", ".join(grown) + " since the last report"


def worst(parts: Iterable[tuple[int, str]]) -> tuple[int, str]:
    """(level, message) of several checks: the highest level, and the messages of the
    checks that are not OK joined with '; ' ("ok" when all are)."""
    parts = list(parts)
    level = max((lvl for lvl, _ in parts), default=OK)
    message = "; ".join(msg for lvl, msg in parts if lvl > OK and msg)
    return level, message or "ok"
