"""What every benchmark section shares: percentiles, the machine's speed and load.

Figures from different machines (or one machine under different load) compare only as
ratios to `reference_workload`, timed in the same run; `cpu_steal_ticks` says how much
CPU time the hypervisor took meanwhile.
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path
from typing import Any

from cdm_ros import __version__
from cdm_ros.speed import reference_workload

__all__ = ["cpu_steal_ticks", "machine_info", "percentiles", "reference_workload",
           "steal_pct"]


def percentiles(values: Any, digits: int = 3) -> dict[str, float]:
    """p50 / p99 / mean / n of a 1-D sequence of timings, in the unit they come in."""
    import numpy as np

    v = np.asarray(values, dtype=float)
    return {"p50": round(float(np.percentile(v, 50)), digits),
            "p99": round(float(np.percentile(v, 99)), digits),
            "mean": round(float(v.mean()), digits), "n": len(v)}


def cpu_steal_ticks() -> tuple[int, int] | None:
    """(steal, total) CPU ticks of the whole machine so far, from /proc/stat (Linux).

    On a virtual machine, steal is time the hypervisor gave this machine's CPUs to
    someone else; a tail latency measured while it is high says more about the host
    than about the code. None where /proc/stat does not exist or has no steal column.
    """
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
    except OSError:
        return None
    ticks = [int(f) for f in fields[1:9]]  # user nice system idle iowait irq softirq steal
    return (ticks[7], sum(ticks)) if len(ticks) == 8 else None


def steal_pct(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """Share (%) of the CPU time between two `cpu_steal_ticks` readings that was stolen."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return round(100.0 * (after[0] - before[0]) / (after[1] - before[1]), 2)


def machine_info() -> dict[str, Any]:
    info: dict[str, Any] = {
        "cdm_ros": __version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    if hasattr(os, "getloadavg"):  # timings on a busy machine are not comparable
        info["load_average_1m"] = round(os.getloadavg()[0], 2)
    return info
