"""Generate a dataset: trajectories -> shards, in parallel, resumable, deterministic.

Trajectory j of a dataset with seed S is drawn from `np.random.default_rng([S, j])`, so
its content does not depend on how trajectories are split into shards or over workers.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from collections import Counter
from pathlib import Path

import numpy as np

from cdm_ros.constants import CONTACT_STATES
from cdm_ros.dataset.shards import list_shards, read_shard, shard_path, write_shard
from cdm_ros.files import write_json_atomic

DEFAULT_SHARD_TRAJECTORIES = 250

_GENERATORS: dict = {}  # per worker process, onset fraction and world: one loads models


def _generator(onset_fraction: float = 0.0, world: str = "clean"):
    if (onset_fraction, world) not in _GENERATORS:
        from cdm_ros.dataset.segments import TrajectoryGenerator
        from cdm_ros.sim.scenario import ScenarioSampler
        from cdm_ros.sim.simulator import Simulator
        from cdm_ros.sim.world import world_by_name

        _GENERATORS[onset_fraction, world] = TrajectoryGenerator(
            ScenarioSampler(onset_fraction=onset_fraction),
            Simulator(world=world_by_name(world)))
    return _GENERATORS[onset_fraction, world]


def trajectory_rng(seed: int, trajectory: int) -> np.random.Generator:
    return np.random.default_rng([seed, trajectory])


def make_shard(folder: str, index: int, seed: int, first: int, count: int,
               onset_fraction: float = 0.0, world: str = "clean") -> dict:
    """Simulate trajectories [first, first + count) into shard `index` (atomic write).

    This is the unit of work for both the process pool and Ray. Returns the shard's
    per-state sample counts. onset_fraction: share of trajectories whose contact 1
    begins after step 0 (`ScenarioSampler`); world: a name of `cdm_ros.sim.world.WORLDS`
    or a mix of them (`parse_world_mix`), each trajectory in one world.
    """
    from cdm_ros.sim.world import parse_world_mix, world_of_trajectory

    mix = parse_world_mix(world)
    worlds = [world_of_trajectory(mix, seed, j) for j in range(first, first + count)]
    parts = [_generator(onset_fraction, w).samples(trajectory_rng(seed, j), j)
             for j, w in zip(range(first, first + count), worlds)]
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    meta = {"seed": seed, "index": index, "first_trajectory": first, "trajectories": count,
            "onset_fraction": onset_fraction, "world": world,
            "trajectories_per_world": dict(Counter(worlds))}
    write_shard(shard_path(Path(folder), index), arrays, meta)
    return _state_counts(arrays["state"])


def _state_counts(states: np.ndarray) -> dict[str, int]:
    c = Counter(int(s) for s in states)
    return {name: c.get(i, 0) for i, name in enumerate(CONTACT_STATES)}


def _make_shard_args(args: tuple) -> dict:
    return make_shard(*args)


def plan_shards(trajectories: int, per_shard: int) -> list[tuple[int, int, int]]:
    """(index, first trajectory, count) for every shard."""
    return [(k, first, min(per_shard, trajectories - first))
            for k, first in enumerate(range(0, trajectories, per_shard))]


def pending_shards(folder: Path, plan: list[tuple[int, int, int]], seed: int,
                   onset_fraction: float = 0.0, world: str = "clean"
                   ) -> list[tuple[int, int, int]]:
    """Shards of the plan not yet finished (a finished shard must match seed, range,
    onset fraction and world)."""
    todo = []
    for index, first, count in plan:
        path = shard_path(folder, index)
        try:
            _, meta = read_shard(path)
            done = (meta["seed"], meta["first_trajectory"], meta["trajectories"],
                    meta.get("onset_fraction", 0.0), meta.get("world", "clean")
                    ) == (seed, first, count, onset_fraction, world)
        except ValueError:
            done = False
        if not done:
            todo.append((index, first, count))
    return todo


def generate_dataset(out: Path, trajectories: int, seed: int, workers: int | None = None,
                     per_shard: int = DEFAULT_SHARD_TRAJECTORIES, engine: str = "process",
                     progress: bool = True, onset_fraction: float = 0.0,
                     world: str = "clean") -> dict:
    """Generate (or finish) a dataset; writes and returns its manifest. onset_fraction:
    share of trajectories whose contact 1 begins after step 0 (windows in which a
    contact begins, as cdm_node sees at every contact onset); world: the simulated
    world (`cdm_ros.sim.world.WORLDS`) or a mix (`parse_world_mix`)."""
    from cdm_ros.sim.world import parse_world_mix

    if not 0.0 <= onset_fraction <= 1.0:
        raise ValueError(f"onset_fraction must be in [0, 1], got {onset_fraction}")
    parse_world_mix(world)  # a bad name fails here, not in every worker
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / "manifest.json"
    if manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        old_settings = (old.get("seed"), old.get("shard_trajectories"),
                        old.get("onset_fraction", 0.0), old.get("world", "clean"))
        if old_settings != (seed, per_shard, onset_fraction, world):
            raise ValueError(f"{out} holds a dataset with seed {old.get('seed')}, "
                             f"{old.get('shard_trajectories')} trajectories per shard, "
                             f"onset fraction {old_settings[2]} and world {old_settings[3]}; "
                             "use another --out folder")
    plan = plan_shards(trajectories, per_shard)
    todo = pending_shards(out, plan, seed, onset_fraction, world)
    workers = workers or os.cpu_count() or 1
    t0 = time.time()
    args = [(str(out), i, seed, first, count, onset_fraction, world)
            for i, first, count in todo]
    bar = _progress(len(plan), len(plan) - len(todo), trajectories, progress)
    if engine == "ray":
        from cdm_ros.dataset.ray_engine import run_with_ray

        for _ in run_with_ray(make_shard, args):
            bar.update(1)
    elif workers == 1 or len(args) <= 1:
        for a in args:
            _make_shard_args(a)
            bar.update(1)
    else:
        with mp.get_context("fork").Pool(min(workers, len(args))) as pool:
            for _ in pool.imap_unordered(_make_shard_args, args):
                bar.update(1)
    bar.close()
    elapsed = time.time() - t0
    counts, per_world = Counter(), Counter()
    n_samples = 0
    size = 0
    for index, _, count in plan:
        arrays, meta = read_shard(shard_path(out, index))
        counts.update(_state_counts(arrays["state"]))
        per_world.update(meta.get("trajectories_per_world", {meta.get("world", world): count}))
        n_samples += meta["samples"]
        size += shard_path(out, index).stat().st_size
    manifest = {
        "seed": seed, "trajectories": trajectories, "shard_trajectories": per_shard,
        "onset_fraction": onset_fraction, "world": world,
        "trajectories_per_world": dict(sorted(per_world.items())),
        "shards": len(plan), "samples": n_samples, "samples_per_state": dict(counts),
        "bytes": size, "generated_trajectories": sum(c for _, _, c in todo),
        "generation_seconds": round(elapsed, 2), "workers": workers, "engine": engine,
    }
    leftovers = [p.name for p in list_shards(out) if int(p.stem.split("_")[1]) >= len(plan)]
    if leftovers:  # from an earlier, larger run: loaders read every shard, so say so
        manifest["extra_shards"] = leftovers
    write_json_atomic(manifest_path, manifest, sort_keys=False)
    return manifest


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, done: int, trajectories: int, enabled: bool):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, initial=done, unit="shard",
                desc=f"dataset ({trajectories} trajectories)")
