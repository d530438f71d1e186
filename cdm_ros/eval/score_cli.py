"""``cdm score BAG [--json F]``: score a recorded run against the simulator's truth.

Prints, per contact state of the window (single / trans_dual / steady_dual, from
/contact_truth at each cycle's stamp): windows, detection rate, M-RMSE and C-RMSE (cm),
QP error, classifier accuracy; then the inference latency p50/p99 and deadline misses,
and per topic the messages published (the nodes' count files, stored in the bag by the
recorder) against those recorded. Exit status 0, or 1 when a message was lost.
See `cdm_ros.eval.score` for the definitions.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 folder recorded by `cdm demo` (the recorder)")
    parser.add_argument("--json", metavar="F", default=None, help="also write the report here")
    parser.add_argument("--seed", type=int, default=0, help="k-means seed for C-RMSE")


def _jsonable(obj):
    if isinstance(obj, float) and math.isnan(obj):
        return None
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    return obj


def run(args: argparse.Namespace) -> int:
    from cdm_ros.eval.score import format_report, lost_messages, score_bag

    bag = Path(args.bag)
    if not (bag / "metadata.yaml").is_file():
        print(f"cdm score: {bag} is not a rosbag2 folder (no metadata.yaml)")
        return 2
    report = score_bag(bag, seed=args.seed)
    print(format_report(report))
    if args.json:
        Path(args.json).write_text(json.dumps(_jsonable(report), indent=2) + "\n")
    lost = lost_messages(report)
    if lost:
        print(f"cdm score: messages lost: {lost}")
        return 1
    return 0
