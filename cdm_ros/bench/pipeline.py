"""`cdm bench` section `pipeline`: what each process of the live loop costs per message.

The four nodes and the recorder run as `cdm demo` runs them (by default separate
processes, DDS on localhost, the simulator replaying MuJoCo physics at a real-time
factor, refinement on);
once cdm_node estimates, every process's CPU time (user + system, /proc/<pid>/stat) is
read over a steady window. Reported per process:
- `core_share`: CPU seconds per wall second (the share of one core it took);
- `core_share_at_1khz`: CPU seconds per second of sensor input (wall seconds x real-time
  factor): the share of a core it would need at real time, 1 kHz, if its cost is per
  message (equal to `core_share` at the default real-time factor 1; cdm_node's and
  qp_checker_node's cost is mostly per 16 ms cycle, which a lower factor does not slow);
beside `meta.reference_ms.pipeline`, the fixed workload `cdm bench` times before each
section (`cdm_ros.bench.reference_workload`), so that figures compare across machines.
The same is then measured for the other compositions of the estimators
(`cdm_ros.demo.COMPOSITIONS`: dob_node + cdm_node, or all three, in one process).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

DEFAULT_RTF = 1.0
"""Real-time factor of the measured run (what `cdm demo` uses)."""
WINDOW_S = 10.0
"""Wall seconds over which the CPU time is read."""


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process (/proc/<pid>/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure(real_time_factor: float = DEFAULT_RTF, window_s: float = WINDOW_S,
            model_dir: str = "", composition: str = "separate") -> dict:
    """Run the pipeline, read every process's CPU over `window_s`; see the module doc.
    composition: how the estimators run (`cdm_ros.demo.COMPOSITIONS`)."""
    from cdm_ros.demo import Pipeline, PipelineConfig

    with tempfile.TemporaryDirectory(prefix="cdm_bench_pipeline_") as tmp:
        cfg = PipelineConfig(bag=Path(tmp) / "bag", seed=0, real_time_factor=real_time_factor,
                             scenarios=0, model_dir=model_dir, composition=composition)
        pipeline = Pipeline(cfg)
        try:
            pipeline.start()
            pipeline.wait_for_estimates()
            procs = {p.name: p.proc.pid for p in pipeline.nodes}
            before = {n: _cpu_s(pid) for n, pid in procs.items()}
            t0 = time.monotonic()
            time.sleep(window_s)
            after = {n: _cpu_s(pid) for n, pid in procs.items()}
            wall = time.monotonic() - t0
        finally:
            pipeline.kill_all()
    share = {n: (after[n] - before[n]) / wall for n in procs}
    return {"real_time_factor": real_time_factor, "composition": composition,
            "window_s": round(wall, 2),
            "core_share": {n: round(v, 3) for n, v in share.items()},
            "core_share_at_1khz": {n: round(v / real_time_factor, 3)
                                   for n, v in share.items()},
            "total_core_share_at_1khz": round(sum(share.values()) / real_time_factor, 3)}


def run_bench(repeats: int | None = None) -> dict:
    """The `pipeline` section: one measured run of `cdm demo`'s composition (repeats:
    runs, default 1, the last kept with the spread of the totals), then one of each
    other composition (`compositions`: per-process shares and totals; the composed
    process's share is that of the nodes inside it)."""
    from cdm_ros.demo import COMPOSITIONS, DEFAULT_COMPOSITION

    runs = [measure(composition=DEFAULT_COMPOSITION) for _ in range(max(1, repeats or 1))]
    out = runs[-1]
    if len(runs) > 1:
        totals = [r["total_core_share_at_1khz"] for r in runs]
        out["total_core_share_at_1khz_range"] = [min(totals), max(totals)]
    out["compositions"] = {}
    for composition in COMPOSITIONS:
        if composition != DEFAULT_COMPOSITION:
            other = measure(composition=composition)
            out["compositions"][composition] = {
                k: other[k] for k in ("core_share_at_1khz", "total_core_share_at_1khz")}
    return {"pipeline": out}
