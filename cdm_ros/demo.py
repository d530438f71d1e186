"""``cdm demo``: run the whole CDM pipeline on the simulated Gen3.

Until the runtime (issue 5) lands, this runs what exists in the checkout and says what
is missing: for each pipeline stage it reports ``ok`` (with a small real check, e.g. the
robot description loaded in Pinocchio and MuJoCo) or ``missing (issue N)``, and exits 0.
``--duration`` and ``--bag`` are accepted now and used once the runtime lands (closed-loop
run length, and where to record the rosbag).
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType


@dataclass(frozen=True)
class Stage:
    name: str
    module: str
    """Module (or package) that must exist for the stage to count as present."""
    issue: int
    """Issue that implements the stage."""
    check: Callable[[ModuleType], str] | None = None
    """Small real check on the imported module; returns a one-line summary."""


class StageMissing(Exception):
    """A module of this checkout that the stage needs does not exist yet."""


def _import_stage_module(path: str) -> ModuleType:
    """Import ``path``; raise StageMissing only if a cdm_ros module is absent.

    A missing third-party package, or any other error inside the module, propagates:
    that is a real failure, not a stage that is yet to be written.
    """
    try:
        return importlib.import_module(path)
    except ModuleNotFoundError as exc:
        if exc.name and (exc.name == "cdm_ros" or exc.name.startswith("cdm_ros.")):
            raise StageMissing(exc.name) from exc
        raise


def _unwrap(obj, attr: str):
    """The model inside what a loader returned: ``obj``, ``obj[0]`` or ``obj.<attr>``."""
    if isinstance(obj, tuple):
        obj = obj[0]
    if not hasattr(obj, "nq") and hasattr(obj, attr):
        obj = getattr(obj, attr)
    return obj


def check_robot(loaders: ModuleType) -> str:
    """Load the description in both engines; report nq and total mass of each.

    Mass is that of every link, base_link included (Pinocchio keeps the fixed base's
    inertia on the universe joint, which ``computeTotalMass`` leaves out).
    """
    pin_model = _unwrap(loaders.load_pinocchio(), "model")
    pin_mass = float(sum(inertia.mass for inertia in pin_model.inertias))
    mj_model = _unwrap(loaders.load_mujoco(), "model")
    mj_mass = float(mj_model.body_mass.sum())
    return (
        f"Pinocchio nq={pin_model.nq} mass={pin_mass:.4f} kg; "
        f"MuJoCo nq={mj_model.nq} mass={mj_mass:.4f} kg"
    )


def check_package(package: ModuleType) -> str:
    """Import every module of a stage package; an empty package counts as missing."""
    names = sorted(m.name for m in pkgutil.iter_modules(package.__path__))
    if not names:
        raise StageMissing(package.__name__)
    for name in names:
        _import_stage_module(f"{package.__name__}.{name}")
    return "imports: " + ", ".join(names)


def check_nodes(package: ModuleType) -> str:
    """The four node modules exist and are not the placeholders of issue 2."""
    names = ("sim_driver_node", "dob_node", "cdm_node", "qp_checker_node")
    placeholders = []
    for name in names:
        mod = _import_stage_module(f"{package.__name__}.{name}")
        if getattr(mod, "PLACEHOLDER", False):
            placeholders.append(name)
    if placeholders:
        raise StageMissing("placeholders: " + ", ".join(placeholders))
    return "entry points: " + ", ".join(names)


STAGES: tuple[Stage, ...] = (
    Stage("robot", "cdm_ros.robot.loaders", 2, check_robot),
    Stage("sim", "cdm_ros.sim", 3, check_package),
    Stage("dob", "cdm_ros.estimation", 3, check_package),
    Stage("dataset", "cdm_ros.dataset", 3, check_package),
    Stage("qp", "cdm_ros.qp", 4, check_package),
    Stage("inference", "cdm_ros.inference", 5, check_package),
    Stage("nodes", "cdm_ros.nodes", 5, check_nodes),
)


def run_stage(stage: Stage) -> tuple[bool, str]:
    """(present, detail) for one stage; real errors propagate."""
    try:
        module = _import_stage_module(stage.module)
        detail = stage.check(module) if stage.check else "importable"
    except StageMissing as exc:
        return False, f"missing (issue {stage.issue}): {exc}"
    return True, f"ok: {detail}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--duration",
        type=float,
        default=30.0,
        help="closed-loop run length in seconds (used once the runtime lands, issue 5)",
    )
    parser.add_argument(
        "--bag",
        default=None,
        help="record the run into this rosbag2 folder (used once the runtime lands)",
    )


def run(args: argparse.Namespace) -> int:
    print("cdm demo: pipeline stages in this checkout")
    missing = []
    for stage in STAGES:
        present, detail = run_stage(stage)
        print(f"  {stage.name:<10} {detail}", flush=True)
        if not present:
            missing.append(stage)
    if missing:
        issues = sorted({s.issue for s in missing})
        print(
            "missing: "
            + ", ".join(s.name for s in missing)
            + " (issues "
            + ", ".join(str(i) for i in issues)
            + "); the closed-loop demo"
            + f" (--duration {args.duration:g} s"
            + (f", --bag {args.bag}" if args.bag else "")
            + ") runs once they land."
        )
    else:
        print(
            "all stages present; the closed-loop demo arrives with issue 5 (runtime)."
        )
    return 0
