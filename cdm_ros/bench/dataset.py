"""Benchmark of dataset generation on one core: simulation + sensors + DOB + segmentation."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from cdm_ros.dataset.generate import make_shard, trajectory_rng
from cdm_ros.dataset.shards import shard_path

PAPER_TRAJECTORIES = 6_144_000


def run_bench(repeats: int = 200) -> dict:
    """Time `repeats` trajectories in this process (one core) and break the time down."""
    from cdm_ros.dataset.segments import TrajectoryGenerator

    gen = TrajectoryGenerator()
    gen.samples(trajectory_rng(999, 0), 0)  # warm-up: caches, first allocations
    parts = {"scenario": 0.0, "simulation": 0.0, "observer": 0.0, "segmentation": 0.0}
    t_start = time.perf_counter()
    for j in range(repeats):
        rng = trajectory_rng(999, j + 1)
        t0 = time.perf_counter()
        scenario = gen.sampler.sample(rng)
        t1 = time.perf_counter()
        rec = gen.sim.rollout(scenario, rng)
        t2 = time.perf_counter()
        gen.dob.run(rec.q, rec.qd, rec.tau_joint, rec.wrench_mount)
        t3 = time.perf_counter()
        parts["scenario"] += t1 - t0
        parts["simulation"] += t2 - t1
        parts["observer"] += t3 - t2
    total_sim = time.perf_counter() - t_start
    # Segmentation is measured through the full per-trajectory path it belongs to.
    t0 = time.perf_counter()
    for j in range(repeats // 4):
        gen.samples(trajectory_rng(999, j + 1), j)
    full = (time.perf_counter() - t0) / max(repeats // 4, 1)
    parts["segmentation"] = max(full - total_sim / repeats, 0.0) * repeats
    per_traj = {k: round(v / repeats * 1e3, 3) for k, v in parts.items()}
    with tempfile.TemporaryDirectory() as tmp:
        make_shard(tmp, 0, 999, 0, 20)
        bytes_per_traj = shard_path(Path(tmp), 0).stat().st_size / 20
    rate = 1.0 / full
    cores = os.cpu_count() or 1
    return {"dataset": {
        "trajectories_per_s_per_core": round(rate, 1),
        "ms_per_trajectory": round(full * 1e3, 2),
        "ms_per_trajectory_by_stage": per_traj,
        "trajectories_timed": repeats,
        "disk_gb_per_million_trajectories": round(bytes_per_traj * 1e6 / 1e9, 1),
        "paper_dataset_hours": {  # the paper's 6.144M trajectories
            f"this_machine_{cores}_cores": round(PAPER_TRAJECTORIES / (rate * cores) / 3600, 1),
            "64_cores": round(PAPER_TRAJECTORIES / (rate * 64) / 3600, 2)},
    }}
