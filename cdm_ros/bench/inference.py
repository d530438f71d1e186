"""Benchmark of the inference loop: CDM alone and CDM + physics refinement.

Observations come from fresh simulated trajectories (seed 1999, never used in training),
cycled through; every inference is timed as the node would see it (one `step`).
Wall time is what the 16 ms loop sees; the thread's CPU time beside it (`*_cpu_ms`)
excludes time the thread was not running (preempted, or its CPU stolen by the
hypervisor), so a p99 far above its CPU p99 is the machine's, not the code's.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from cdm_ros.bench.timing import percentiles
from cdm_ros.dataset.generate import trajectory_rng
from cdm_ros.dataset.segments import TrajectoryGenerator
from cdm_ros.eval.experiments import TABLE3_ENDS, make_window
from cdm_ros.robot.kinematics import Kinematics

if TYPE_CHECKING:
    from cdm_ros.inference.engine import CDMEngine
    from cdm_ros.inference.refinement import Refinement

BENCH_SEED = 1999


def _windows(n_traj: int = 8) -> list:
    gen, kin = TrajectoryGenerator(), Kinematics()
    out = []
    for j in range(n_traj):
        scenario, rec, w_hat = gen.simulate(trajectory_rng(BENCH_SEED, j))
        second = scenario.contacts[1].start_step if len(scenario.contacts) > 1 else None
        out += [make_window(rec, w_hat, int(e), second, kin, gen.dob) for e in TABLE3_ENDS]
    return out


def run_bench(repeats: int = 1000) -> dict:
    """Time `repeats` (at least 1000, so that p99 means something) inferences."""
    from cdm_ros.inference.engine import CDMEngine
    from cdm_ros.inference.refinement import Refinement

    return time_loop(CDMEngine(seed=0), Refinement(), _windows(), max(repeats, 1000))


def time_loop(engine: CDMEngine, refinement: Refinement, windows: list, n: int,
              warmup: int = 20, trajectory_windows: int = len(TABLE3_ENDS)) -> dict:
    """Wall and thread-CPU latency (ms) of `n` engine steps, then of `n` refined steps.

    The refined steps run as cdm_node runs them (`RefiningEngine`: Algorithm 2 and the
    refinement's history, the whole window passed), through the windows in order, the
    history reset at the start of each trajectory (every `trajectory_windows`), so the
    anchored dual-contact path is timed where it occurs."""
    from cdm_ros.inference.refining_engine import RefiningEngine

    refining = RefiningEngine(engine, refinement)
    for w in windows[:warmup]:  # onnxruntime allocations, caches
        refining.refine_step(w.obs)
    plain, refined, plain_cpu, refined_cpu = [], [], [], []
    for i in range(n):
        w = windows[i % len(windows)]
        t0, c0 = time.perf_counter(), time.thread_time()
        engine.step(w.obs)
        plain.append((time.perf_counter() - t0) * 1e3)
        plain_cpu.append((time.thread_time() - c0) * 1e3)
    for i in range(n):
        if i % trajectory_windows == 0:
            refining.reset_history()
        w = windows[i % len(windows)]
        t0, c0 = time.perf_counter(), time.thread_time()
        refining.refine_step(w.obs)
        refined.append((time.perf_counter() - t0) * 1e3)
        refined_cpu.append((time.thread_time() - c0) * 1e3)
    return {"inference_ms": percentiles(plain),
            "inference_refined_ms": percentiles(refined),
            "inference_cpu_ms": percentiles(plain_cpu),
            "inference_refined_cpu_ms": percentiles(refined_cpu)}
