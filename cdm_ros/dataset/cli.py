"""`cdm dataset`: simulate contact trajectories into dataset shards."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from cdm_ros.dataset.generate import DEFAULT_SHARD_TRAJECTORIES, generate_dataset
from cdm_ros.sim.world import WORLDS, parse_world_mix


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trajectories", type=int, required=True,
                        help="number of 300 ms trajectories to simulate")
    parser.add_argument("--seed", type=int, required=True,
                        help="dataset seed (trajectory j uses rng([seed, j]))")
    parser.add_argument("--out", type=Path, required=True, help="dataset folder")
    parser.add_argument("--workers", type=int, default=None,
                        help="worker processes (default: all cores)")
    parser.add_argument("--shard-trajectories", type=int, default=DEFAULT_SHARD_TRAJECTORIES,
                        help="trajectories per shard")
    parser.add_argument("--engine", choices=("process", "ray"), default="process",
                        help="local process pool, or Ray tasks (needs the `ray` extra)")
    parser.add_argument("--onset-fraction", type=float, default=0.0,
                        help="share of trajectories whose first contact begins after step "
                             "0, so that windows in which a contact begins are in the data "
                             "(default 0: every trajectory starts in contact, as the paper)")
    parser.add_argument("--world", default="clean",
                        help="simulated world: clean (the paper's) or one with a real "
                             f"robot's gaps ({', '.join(WORLDS)}; cdm_ros/sim/world.py), "
                             "or a mix, each trajectory drawing its world: "
                             "clean:0.5,all_gaps:0.5")


def run(args: argparse.Namespace) -> int:
    if args.trajectories <= 0:
        raise SystemExit("cdm dataset: --trajectories must be positive")
    if not 0.0 <= args.onset_fraction <= 1.0:
        raise SystemExit("cdm dataset: --onset-fraction must be in [0, 1]")
    try:
        parse_world_mix(args.world)
    except ValueError as err:
        raise SystemExit(f"cdm dataset: --world: {err}") from None
    manifest = generate_dataset(args.out, args.trajectories, args.seed, args.workers,
                                args.shard_trajectories, args.engine,
                                onset_fraction=args.onset_fraction, world=args.world)
    print(json.dumps(manifest, indent=2))
    return 0
