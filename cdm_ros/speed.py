"""The machine's speed at this moment: a fixed reference workload, and busy processes
that slow a machine down on purpose (`cdm demo --cpu-hogs`)."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable


def reference_workload() -> float:
    """Milliseconds of a fixed single-threaded workload like the package's hot loops
    (Python over small numpy arrays): the machine's speed at that moment. Every `cdm
    bench` records it per section (`meta.reference_ms`), so that figures from different
    machines, or from one machine under different load, compare as ratios."""
    import numpy as np

    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((13, 13)), rng.standard_normal(13)
    t0 = time.perf_counter()
    acc = 0.0
    for _ in range(20000):
        acc += float((a @ b).sum())
        b = np.tanh(b + 1e-3)
    return (time.perf_counter() - t0) * 1e3


def start_cpu_hogs(n: int, preexec_fn: Callable[[], None] | None = None
                   ) -> list[subprocess.Popen]:
    """n processes that each keep one core busy (a Python busy loop at the caller's
    priority) until `stop_cpu_hogs`: on a machine with C cores and nothing else running,
    a single-threaded workload then gets C / (n + 1) of a core when n + 1 > C."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"],
                             preexec_fn=preexec_fn) for _ in range(max(0, n))]


def stop_cpu_hogs(hogs: list[subprocess.Popen]) -> None:
    for hog in hogs:
        hog.kill()
    for hog in hogs:
        hog.wait()
