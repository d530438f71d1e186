"""`cdm export`: trained checkpoints (a `cdm train --out` folder) -> ONNX models folder.

Writes sdf.onnx, encoder.onnx, denoiser.onnx, encoder_nosdf.onnx, denoiser_nosdf.onnx,
classifier.onnx (those whose part was trained), normalization.json and model_card.json
(I/O names and shapes, architectures, schedule, metrics, versions). Every ONNX file is
checked against its torch network on random inputs before the command succeeds.

Example:  cdm export --ckpt runs/s0 --out models/
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cdm_ros.model.export import export_models


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ckpt", type=Path, required=True,
                        help="training output folder (cdm train --out)")
    parser.add_argument("--out", type=Path, required=True, help="models folder to write")


def run(args: argparse.Namespace) -> int:
    card = export_models(args.ckpt, args.out)
    total = 0
    for net in card["networks"].values():
        size = (args.out / net["file"]).stat().st_size
        total += size
        print(f"{net['file']:24s} {size / 1e6:6.2f} MB  |onnx - torch| {net['max_abs_diff']:.1e}")
    print(f"{len(card['networks'])} networks, {total / 1e6:.1f} MB -> {args.out}")
    return 0
