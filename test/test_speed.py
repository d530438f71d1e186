"""The reference workload and the CPU hogs of cdm_ros/speed.py."""

from __future__ import annotations

import os
import time
from pathlib import Path

from cdm_ros.speed import reference_workload, start_cpu_hogs, stop_cpu_hogs


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_a_hog_burns_cpu_until_stopped() -> None:
    hogs = start_cpu_hogs(1)
    try:
        assert hogs[0].poll() is None
        before = _cpu_s(hogs[0].pid)
        time.sleep(1.0)
        assert _cpu_s(hogs[0].pid) - before > 0.05  # busy even on a loaded machine
    finally:
        stop_cpu_hogs(hogs)
    assert hogs[0].poll() is not None
    assert start_cpu_hogs(0) == []


def test_the_reference_workload_is_a_positive_time() -> None:
    assert reference_workload() > 0
