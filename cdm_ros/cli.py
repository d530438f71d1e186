"""The ``cdm`` command: one entry point, subcommands implemented in their own modules.

Each subcommand lives in a module that exposes::

    def add_arguments(parser: argparse.ArgumentParser) -> None: ...
    def run(args: argparse.Namespace) -> int: ...

and is registered by one line in :data:`SUBCOMMANDS` below. Modules are imported
lazily, only for the subcommand being run, so ``cdm --help`` is fast and never imports
torch, mujoco or rclpy.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from types import ModuleType
from typing import NamedTuple

from cdm_ros import __version__


class Subcommand(NamedTuple):
    module: str
    """Dotted path of the module providing ``add_arguments(parser)`` and ``run(args)``."""
    help: str
    """One line for ``cdm --help``."""


# name -> module. Add a subcommand by adding one line here and writing its module.
SUBCOMMANDS: dict[str, Subcommand] = {
    "generate-robot": Subcommand(
        "cdm_ros.robot.build_description", "generate the Gen3 URDF and link meshes"
    ),
    "dataset": Subcommand(
        "cdm_ros.dataset.cli", "generate or inspect the training dataset"
    ),
    "train": Subcommand(
        "cdm_ros.model.train_cli", "train the CDM networks (needs torch)"
    ),
    "export": Subcommand("cdm_ros.model.export_cli", "export trained networks to ONNX"),
    "bench": Subcommand("cdm_ros.bench.cli", "benchmark inference latency"),
    "eval": Subcommand("cdm_ros.eval.cli", "run the paper's evaluation experiments"),
    "demo": Subcommand(
        "cdm_ros.demo", "run the whole pipeline on the simulated Gen3, record and score it"
    ),
    "score": Subcommand(
        "cdm_ros.eval.score_cli", "score a recorded rosbag against truth"
    ),
    "calibrate": Subcommand(
        "cdm_ros.bag.calibrate", "estimate the sensors' noise and F/T bias from a rosbag"
    ),
    "render": Subcommand(
        "cdm_ros.eval.render", "draw the robot and the estimates at an instant of a rosbag"
    ),
    "replay": Subcommand(
        "cdm_ros.nodes.replay", "run the estimators offline on a rosbag's inputs"
    ),
}


def load_subcommand(name: str) -> ModuleType:
    """Import the module of subcommand ``name`` (an ImportError propagates unchanged)."""
    return importlib.import_module(SUBCOMMANDS[name].module)


def _selected_command(argv: list[str]) -> str | None:
    """The subcommand name in ``argv``: its first argument that is not an option."""
    for arg in argv:
        if arg == "--":
            return None
        if not arg.startswith("-"):
            return arg
    return None


def build_parser(
    selected: str | None = None, module: ModuleType | None = None
) -> argparse.ArgumentParser:
    """The ``cdm`` parser; only ``selected``'s module adds its arguments."""
    parser = argparse.ArgumentParser(
        prog="cdm",
        description="Contact Diffusion Model (CDM) tools for the Kinova Gen3.",
    )
    parser.add_argument("--version", action="version", version=f"cdm_ros {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="<command>", title="commands")
    for name, spec in SUBCOMMANDS.items():
        description = None
        if name == selected and module is not None and module.__doc__:
            description = module.__doc__.strip()
        p = sub.add_parser(
            name,
            help=spec.help,
            description=description or spec.help,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        if name == selected and module is not None:
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``cdm`` with ``argv`` (default: ``sys.argv[1:]``); returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    name = _selected_command(argv)
    module = load_subcommand(name) if name in SUBCOMMANDS else None
    parser = build_parser(name, module)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    status = args._run(args)
    return 0 if status is None else int(status)


if __name__ == "__main__":
    sys.exit(main())
