"""Header stamps as integer nanoseconds (exact, comparable, hashable).

A stamp is read from any object with `sec` and `nanosec` (builtin_interfaces/Time from
rclpy or from a rosbags message). Integers avoid float rounding when two topics of one
sample must carry *identical* stamps and are matched on them.
"""

from __future__ import annotations

NS_PER_S = 1_000_000_000


def stamp_to_ns(stamp) -> int:
    """Nanoseconds of a builtin_interfaces/Time-like object (`sec`, `nanosec`)."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def ns_to_sec_nanosec(ns: int) -> tuple[int, int]:
    """(sec, nanosec) of a non-negative time in ns, for builtin_interfaces/Time."""
    ns = int(ns)
    if ns < 0:
        raise ValueError(f"negative stamp {ns} ns")
    return ns // NS_PER_S, ns % NS_PER_S


def seconds_to_ns(seconds: float) -> int:
    """A duration (s) as rounded integer ns."""
    return round(float(seconds) * NS_PER_S)
