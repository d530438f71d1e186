"""Benchmark of the inference loop: CDM alone and CDM + physics refinement.

Observations come from fresh simulated trajectories (seed 1999, never used in training),
cycled through; every inference is timed as the node would see it (one `step`).
"""

from __future__ import annotations

import time

import numpy as np

from cdm_ros.dataset.generate import trajectory_rng
from cdm_ros.dataset.segments import TrajectoryGenerator
from cdm_ros.eval.experiments import TABLE3_ENDS, make_window
from cdm_ros.robot.kinematics import Kinematics

BENCH_SEED = 1999


def _windows(n_traj: int = 8) -> list:
    gen, kin = TrajectoryGenerator(), Kinematics()
    out = []
    for j in range(n_traj):
        scenario, rec, w_hat = gen.simulate(trajectory_rng(BENCH_SEED, j))
        second = scenario.contacts[1].start_step if len(scenario.contacts) > 1 else None
        out += [make_window(rec, w_hat, int(e), second, kin) for e in TABLE3_ENDS]
    return out


def _stats(ms: list[float]) -> dict:
    v = np.asarray(ms)
    return {"p50": round(float(np.percentile(v, 50)), 3),
            "p99": round(float(np.percentile(v, 99)), 3),
            "mean": round(float(v.mean()), 3), "n": len(v)}


def run_bench(repeats: int = 1000) -> dict:
    from cdm_ros.inference.engine import CDMEngine
    from cdm_ros.inference.refined import Refinement

    engine, refinement = CDMEngine(seed=0), Refinement()
    windows = _windows()
    for w in windows[:20]:  # warm-up: onnxruntime allocations, caches
        refinement(engine.step(w.obs), w.q, w.w_hat)
    plain, refined = [], []
    for i in range(max(repeats, 1000)):
        w = windows[i % len(windows)]
        t0 = time.perf_counter()
        est = engine.step(w.obs)
        t1 = time.perf_counter()
        refinement(est, w.q, w.w_hat)
        t2 = time.perf_counter()
        plain.append((t1 - t0) * 1e3)
        refined.append((t2 - t0) * 1e3)
    return {"inference_ms": _stats(plain), "inference_refined_ms": _stats(refined)}
