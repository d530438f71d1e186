"""``cdm score BAG [--json F]``: score a recorded run against the simulator's truth.

Prints, per contact state of the window (single / trans_dual / steady_dual, from
/contact_truth at each cycle's stamp): windows, detection rate, M-RMSE and C-RMSE (cm),
QP error, classifier accuracy; then the inference latency p50/p99 and deadline misses,
and per topic the messages published (the nodes' count files, stored in the bag by the
recorder) against those recorded. See `cdm_ros.eval.score` for the definitions.

A bag whose recorder was stopped mid-write (the mcap file cut short, or no
metadata.yaml) is scored on what it holds, after one warning on stderr saying how many
messages were recovered. A bag that cannot be read (no bag there, a half-written
metadata.yaml, a file that is not MCAP) is one line on stderr naming the file.
Exit status 0; 1 when the bag cannot be read or a message was lost (published but not
in the bag, which includes what a cut-short bag lost).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from cdm_ros.files import write_json_atomic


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


def _err(message: str) -> None:
    print(f"cdm score: {message}", file=sys.stderr, flush=True)


def _score(bag: Path, seed: int) -> dict:
    """score_bag(bag), each TruncatedBagWarning printed as one line on stderr."""
    from cdm_ros.bag.reader import truncation_reported
    from cdm_ros.eval.score import score_bag

    with truncation_reported("cdm score"):
        return score_bag(bag, seed=seed)


def run(args: argparse.Namespace) -> int:
    from cdm_ros.bag.reader import BagError
    from cdm_ros.eval.score import format_report, lost_messages

    try:
        report = _score(Path(args.bag), args.seed)
    except BagError as err:
        _err(f"error: {err}")
        return 1
    print(format_report(report))
    if args.json:
        write_json_atomic(args.json, _jsonable(report), sort_keys=False)
    lost = lost_messages(report)
    if lost:
        _err(f"messages lost: {lost}")
        return 1
    return 0
