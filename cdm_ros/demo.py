"""``cdm demo``: run the whole CDM pipeline on the simulated Gen3, record it, score it.

    cdm demo [--duration S] [--bag DIR] [--seed S] [--real-time-factor R] [--model-dir D]
             [--withhold-onsets] [--cdm-param NAME:=VALUE ...] [--cpu-hogs N]
             [--composition separate|dob_cdm|dob_cdm_qp]

1. Checks the checkout (each pipeline stage importable, the robot loads, models found).
2. Starts, as separate processes on this machine's DDS (discovery on localhost unless
   the user set ROS_AUTOMATIC_DISCOVERY_RANGE): the recorder (every topic into the
   rosbag2 DIR, default bags/demo_<time>), dob_node, cdm_node, qp_checker_node (with
   --composition dob_cdm / dob_cdm_qp: dob_node and cdm_node, or all three, in one
   process, `cdm_ros.nodes.composed_node`), then, once they are all discovered,
   sim_driver_node (which also waits for its subscribers).
3. Runs S seconds (default 30, wall clock) of simulated contact scenarios at the
   real-time factor R (default 1.0: real time; on a 2-core machine the five processes
   then take both cores and cdm_node publishes fewer than 62.5 cycles per second, nothing
   is lost: docs/eval/settings.md#demo-real-time-factor), then stops the nodes in
   data-flow order with SIGINT (waiting for each, then SIGTERM, then SIGKILL), the
   recorder last, so it receives everything the others published.
4. Scores the bag (`cdm score DIR`) and prints the table: per contact state M-RMSE,
   C-RMSE, QP error, classifier accuracy; latency p50/p99 and deadline misses; messages
   published vs recorded per topic.
Logs and the nodes' count files are in DIR.logs/. Exit status 0 when every node ran and
exited cleanly and no message was lost; 1 otherwise; 3 when the checkout lacks a stage
or the exported models.
"""

from __future__ import annotations

import argparse
import faulthandler
import importlib
import json
import os
import pkgutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

from cdm_ros.speed import reference_workload, start_cpu_hogs, stop_cpu_hogs

EXIT_NOT_AVAILABLE = 3


def _terminate_with_parent() -> None:
    """In the child: get SIGTERM when the demo process dies, however it dies (Linux
    prctl PR_SET_PDEATHSIG), so a crashed demo never leaves nodes running."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the demo's own cleanup still applies
        pass


# ----------------------------------------------------------------- checkout stages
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
    """Import ``path``; raise StageMissing only if a cdm_ros module is absent."""
    try:
        return importlib.import_module(path)
    except ModuleNotFoundError as exc:
        if exc.name and (exc.name == "cdm_ros" or exc.name.startswith("cdm_ros.")):
            raise StageMissing(exc.name) from exc
        raise


def _unwrap(obj, attr: str):
    if isinstance(obj, tuple):
        obj = obj[0]
    if not hasattr(obj, "nq") and hasattr(obj, attr):
        obj = getattr(obj, attr)
    return obj


def check_robot(loaders: ModuleType) -> str:
    """Load the description in both engines; report nq and total mass of each."""
    pin_model = _unwrap(loaders.load_pinocchio(), "model")
    pin_mass = float(sum(inertia.mass for inertia in pin_model.inertias))
    mj_model = _unwrap(loaders.load_mujoco(), "model")
    mj_mass = float(mj_model.body_mass.sum())
    return (f"Pinocchio nq={pin_model.nq} mass={pin_mass:.4f} kg; "
            f"MuJoCo nq={mj_model.nq} mass={mj_mass:.4f} kg")


def check_package(package: ModuleType) -> str:
    """Import every module of a stage package; an empty package counts as missing."""
    names = sorted(m.name for m in pkgutil.iter_modules(package.__path__))
    if not names:
        raise StageMissing(package.__name__)
    for name in names:
        _import_stage_module(f"{package.__name__}.{name}")
    return "imports: " + ", ".join(names)


def check_nodes(package: ModuleType) -> str:
    names = ("sim_driver_node", "dob_node", "cdm_node", "qp_checker_node")
    placeholders = [n for n in names
                    if getattr(_import_stage_module(f"{package.__name__}.{n}"),
                               "PLACEHOLDER", False)]
    if placeholders:
        raise StageMissing("placeholders: " + ", ".join(placeholders))
    return "entry points: " + ", ".join(names)


def check_models(model_files: ModuleType) -> str:
    try:
        folder = model_files.ModelFiles.open().folder
    except model_files.ModelFileError as err:
        raise StageMissing(str(err)) from err
    return f"model folder {folder}"


STAGES: tuple[Stage, ...] = (
    Stage("robot", "cdm_ros.robot.loaders", 2, check_robot),
    Stage("sim", "cdm_ros.sim", 3, check_package),
    Stage("dob", "cdm_ros.estimation", 3, check_package),
    Stage("qp", "cdm_ros.qp", 4, check_package),
    Stage("inference", "cdm_ros.inference", 5, check_package),
    Stage("models", "cdm_ros.inference.model_files", 5, check_models),
    Stage("nodes", "cdm_ros.nodes", 5, check_nodes),
)


def run_stage(stage: Stage) -> tuple[bool, str]:
    try:
        module = _import_stage_module(stage.module)
        detail = stage.check(module) if stage.check else "importable"
    except StageMissing as exc:
        return False, f"missing (issue {stage.issue}): {exc}"
    return True, f"ok: {detail}"


# ------------------------------------------------------------------ the processes
@dataclass
class NodeProcess:
    name: str
    module: str
    params: dict
    log: Path
    proc: subprocess.Popen | None = None
    flags: tuple[str, ...] = ()
    """Arguments before --ros-args (composed_node's --qp-checker)."""
    node_params: dict | None = None
    """Parameters per node name for a process of several nodes (composed_node): written
    to LOG's folder as a parameter file, given with --params-file."""

    def command(self) -> list[str]:
        cmd = [sys.executable, "-m", self.module, *self.flags, "--ros-args"]
        if self.node_params:
            cmd += ["--params-file", str(self._params_file())]
        for key, value in self.params.items():
            if isinstance(value, bool):
                value = "true" if value else "false"
            cmd += ["-p", f"{key}:={value}"]
        return cmd

    def _params_file(self) -> Path:
        """The node_params as a ROS 2 parameter file (JSON values are YAML)."""
        path = self.log.with_name(f"{self.name}_params.yaml")
        lines = []
        for node, params in (self.node_params or {}).items():
            lines += [f"{node}:", "  ros__parameters:"]
            lines += [f"    {k}: {json.dumps(_param_value(v))}" for k, v in params.items()]
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("\n".join(lines) + "\n")
        return path

    def start(self, env: dict) -> None:
        self.log.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log, "w") as out:
            self.proc = subprocess.Popen(self.command(), stdout=out, stderr=subprocess.STDOUT,
                                         env=env, start_new_session=True,
                                         preexec_fn=_terminate_with_parent)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 15.0) -> int | None:
        """SIGINT, wait; SIGTERM, wait; SIGKILL. Returns the exit status."""
        if self.proc is None:
            return None
        for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 5.0),
                          (signal.SIGKILL, 5.0)):
            if self.proc.poll() is not None:
                break
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
        return self.proc.poll()

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log.read_text().splitlines()[-lines:])
        except OSError:
            return ""


def _param_value(value):
    """A parameter as the parameter file types it: "true"/"false" -> bool, a number
    string -> int or float (what `-p NAME:=VALUE` would make of it)."""
    if not isinstance(value, str):
        return value
    if value in ("true", "false"):
        return value == "true"
    for cast in (int, float):
        try:
            return cast(value)
        except ValueError:
            pass
    return value


COMPOSITIONS = ("separate", "dob_cdm", "dob_cdm_qp")
"""How `cdm demo` runs the estimators: dob_node, cdm_node and qp_checker_node as three
processes, or dob_node + cdm_node in one (`composed_node`, the DOB's estimates handed
over without DDS), or all three in one (`composed_node --qp-checker`)."""
DEFAULT_COMPOSITION = "separate"


@dataclass
class PipelineConfig:
    bag: Path
    seed: int = 0
    real_time_factor: float = 1.0
    scenarios: int = 0
    pause_s: float = 0.2
    model_dir: str = ""
    refine: bool = True
    period_s: float = 0.016
    startup_timeout_s: float = 120.0
    extra: dict = field(default_factory=dict)
    """Extra parameters per node name (e.g. {"cdm": {"threads": 2}})."""
    composition: str = "separate"
    """One of COMPOSITIONS."""

    @property
    def aux(self) -> Path:
        """Logs and count files: DIR.logs next to the bag."""
        return self.bag.with_name(self.bag.name + ".logs")


# (topic, at least this many subscribers, at least this many publishers) that the
# demo's own graph view must show before the simulator starts.
READY_GRAPH = (("/joint_states", 3, 0), ("/base_ft", 2, 0), ("/contact_truth", 1, 0),
               ("/external_joint_torque", 2, 1), ("/external_base_wrench", 2, 1),
               ("/base_wrench_innovation", 2, 1),
               ("/contact_samples", 2, 1), ("/contact_markers", 2, 1),
               ("/contact_state", 1, 1), ("/contact_inputs/joint_state", 2, 1),
               ("/contact_inputs/base_wrench", 2, 1), ("/contact_score", 1, 1),
               ("/diagnostics", 1, 3))


def ready_graph(composition: str) -> tuple[tuple[str, int, int], ...]:
    """READY_GRAPH for a composition (COMPOSITIONS): composed, cdm_node does not
    subscribe to its 1 kHz inputs (one subscriber fewer on each)."""
    if composition == "separate":
        return READY_GRAPH
    from cdm_ros.runtime.topics import CDM_INPUTS, CDM_OPTIONAL_INPUTS

    linked = {t.name for t in (*CDM_INPUTS, *CDM_OPTIONAL_INPUTS)}
    return tuple((t, subs - (t in linked), pubs) for t, subs, pubs in READY_GRAPH)


class Pipeline:
    """The four nodes and the recorder as processes; start, run, stop in order."""

    def __init__(self, cfg: PipelineConfig) -> None:
        from cdm_ros.ros_env import configure_local_dds

        configure_local_dds()
        self.cfg = cfg
        self.env = dict(os.environ)
        aux = cfg.aux
        counts = aux / "counts"

        def params_of(name: str, params: dict) -> dict:
            """A node's parameters: its own, the config's extra ones, its count file."""
            params = {**params, **cfg.extra.get(name, {})}
            if name != "recorder":
                params["count_file"] = str(counts / f"{name}.json")
            return params

        def node(name, module, params):
            return NodeProcess(name, module, params_of(name, params), aux / f"{name}.log")

        self.recorder = node("recorder", "cdm_ros.nodes.recorder_node", {
            "bag": str(cfg.bag), "published_counts_dir": str(counts),
            "count_file": str(aux / "recorder.json")})
        if cfg.composition not in COMPOSITIONS:
            raise ValueError(f"composition must be one of {COMPOSITIONS}, got "
                             f"{cfg.composition!r}")
        cdm = {"seed": cfg.seed, "period_s": cfg.period_s, "refine": cfg.refine}
        if cfg.model_dir:
            cdm["model_dir"] = cfg.model_dir
        estimators = {"dob": ("cdm_ros.nodes.dob_node", {}),
                      "cdm": ("cdm_ros.nodes.cdm_node", cdm),
                      "qp_checker": ("cdm_ros.nodes.qp_checker_node", {})}
        if cfg.composition == "separate":
            self.estimators = [node(name, module, params)
                               for name, (module, params) in estimators.items()]
        else:  # one process; each node's parameters (count file too) by its node name
            with_qp = cfg.composition == "dob_cdm_qp"
            inside = ("dob", "cdm", "qp_checker") if with_qp else ("dob", "cdm")
            node_params = {name: params_of(name, estimators[name][1]) for name in inside}
            self.estimators = [NodeProcess(
                "composed", "cdm_ros.nodes.composed_node", {}, aux / "composed.log",
                flags=("--qp-checker",) if with_qp else (), node_params=node_params)]
            if not with_qp:
                self.estimators.append(node("qp_checker", *estimators["qp_checker"]))
        self.sim = node("sim_driver", "cdm_ros.nodes.sim_driver_node", {
            "seed": cfg.seed, "scenarios": cfg.scenarios,
            "real_time_factor": cfg.real_time_factor, "pause_s": cfg.pause_s,
            "wait_for_subscribers": 3 if cfg.composition == "separate" else 2})
        self.nodes = [self.recorder, *self.estimators, self.sim]
        self.status: dict[str, int | None] = {}
        self.memory: dict[str, list[tuple[float, float]]] = {}
        """Per node: (seconds into run_for, resident MB) samples."""

    def process(self, name: str) -> NodeProcess:
        """The process named `name` (recorder, dob, cdm, qp_checker, composed,
        sim_driver; KeyError for one this composition does not run)."""
        for p in self.nodes:
            if p.name == name:
                return p
        raise KeyError(f"no process {name!r} in composition {self.cfg.composition!r}")

    def _wait_graph(self, deadline: float) -> str | None:
        """None when READY_GRAPH holds; else what is missing (or which process died)."""
        import rclpy
        from rclpy.context import Context

        context = Context()
        rclpy.init(context=context)
        node = rclpy.create_node("cdm_demo_probe", context=context)
        try:
            while time.monotonic() < deadline:
                dead = [p.name for p in self.nodes if p is not self.sim and not p.alive()]
                if dead:
                    return "exited during startup: " + ", ".join(dead)
                missing = [t for t, subs, pubs in ready_graph(self.cfg.composition)
                           if node.count_subscribers(t) < subs or node.count_publishers(t) < pubs]
                if not missing:
                    return None
                time.sleep(0.2)
            return "not discovered in time: " + ", ".join(missing)
        finally:
            node.destroy_node()
            rclpy.shutdown(context=context)

    def start(self) -> None:
        """Start everything; raises RuntimeError with the logs when a node fails."""
        self.recorder.start(self.env)
        for p in self.estimators:
            p.start(self.env)
        problem = self._wait_graph(time.monotonic() + self.cfg.startup_timeout_s)
        if problem:
            raise RuntimeError(problem + "\n" + self.logs())
        self.sim.start(self.env)

    def wait_for_estimates(self, count: int = 10, timeout_s: float = 90.0,
                           clouds: bool = False) -> None:
        """Block until cdm_node has published `count` estimates, listening with a node of
        this process's own: /contact_state messages (every published cycle), or with
        `clouds` /contact_samples (the cycles that found a contact). RuntimeError with the
        logs after timeout_s, or at once when a node other than the simulator exits."""
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import Int8

        from cdm_ros.runtime import topics as T

        context = Context()
        rclpy.init(context=context)
        node = rclpy.create_node("cdm_demo_estimates_probe", context=context)
        got: list = []
        if clouds:
            node.create_subscription(PointCloud2, T.CONTACT_SAMPLES.name,
                                     lambda m: got.append(None), 10)
        else:
            node.create_subscription(Int8, T.CONTACT_STATE.name, got.append, 10)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        try:
            deadline = time.monotonic() + timeout_s
            while len(got) < count:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{len(got)} of {count} estimates in {timeout_s:.0f} s"
                                       "\n" + self.logs(30))
                dead = self._dead_estimators()
                if dead:
                    raise RuntimeError("exited: " + ", ".join(dead) + "\n" + self.logs(30))
                executor.spin_once(timeout_sec=0.1)
        finally:
            executor.shutdown()
            node.destroy_node()
            rclpy.shutdown(context=context)

    def run_for(self, seconds: float, progress: Callable[[str], None] | None = None) -> None:
        """Wait `seconds` (or until the simulator ends); stop early if a node dies. Every
        MEMORY_PERIOD_S each node's resident memory is sampled (`memory`)."""
        start = time.monotonic()
        end, next_sample = start + seconds, start
        while time.monotonic() < end:
            if time.monotonic() >= next_sample:
                next_sample += MEMORY_PERIOD_S
                for p in self.nodes:
                    mb = resident_mb(p.proc.pid) if p.alive() else None
                    if mb is not None:
                        self.memory.setdefault(p.name, []).append(
                            (time.monotonic() - start, mb))
            dead = self._dead_estimators()
            if dead or not self.sim.alive():
                if dead and progress:
                    progress("exited early: " + ", ".join(dead))
                return
            time.sleep(0.2)

    def _dead_estimators(self) -> list[str]:
        """The nodes other than the simulator (which may end on its own) that exited."""
        return [p.name for p in self.nodes if p is not self.sim and not p.alive()]

    def stop(self, drain_s: float = 1.0) -> dict[str, int | None]:
        """Stop in data-flow order, the recorder last; exit status per process."""
        self.status["sim_driver"] = self.sim.stop()
        time.sleep(drain_s)
        for i, p in enumerate(self.estimators):
            self.status[p.name] = p.stop()
            if i == 0 and p.name == "dob":  # its last estimates reach cdm_node
                time.sleep(drain_s)
        time.sleep(drain_s)
        self.status["recorder"] = self.recorder.stop(timeout_s=60.0)
        return self.status

    def kill_all(self) -> None:
        for p in reversed(self.nodes):
            if p.alive():
                p.stop(timeout_s=5.0)

    def logs(self, lines: int = 15) -> str:
        return "\n".join(f"--- {p.name} ({p.log}) ---\n{p.tail(lines)}" for p in self.nodes
                         if p.proc is not None)


MEMORY_PERIOD_S = 5.0
"""How often `Pipeline.run_for` samples the nodes' resident memory."""
MEMORY_WARMUP_S = 30.0
"""Memory growth is measured from the first sample this far into the run (allocations of
the first estimates, caches) to the last."""


def resident_mb(pid: int) -> float | None:
    """Resident memory (MB, VmRSS) of process `pid` from /proc (Linux); None elsewhere or
    when the process is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


def memory_growth(samples: list[tuple[float, float]], warmup_s: float = MEMORY_WARMUP_S
                  ) -> tuple[float, float, float] | None:
    """(MB after warm-up, MB at the end, growth %) of one node's (t, MB) samples; None
    when none was taken after the warm-up (a run shorter than it)."""
    after = [mb for t, mb in samples if t >= warmup_s]
    if not after:
        return None
    return after[0], after[-1], 100.0 * (after[-1] - after[0]) / after[0]


# ------------------------------------------------------------------------- command
DEFAULT_REAL_TIME_FACTOR = 1.0
"""`--real-time-factor` default (module docstring)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=30.0,
                        help="seconds of simulated contact scenarios (default 30)")
    parser.add_argument("--bag", default=None,
                        help="rosbag2 folder to record into (default bags/demo_<time>)")
    parser.add_argument("--seed", type=int, default=0, help="scenario and sampler seed")
    parser.add_argument("--real-time-factor", type=float, default=None,
                        help="simulator speed, 1 = real time (default 1.0; lower it on a "
                        "loaded machine)")
    parser.add_argument("--model-dir", default="", help="exported models (default search)")
    parser.add_argument("--withhold-onsets", action="store_true",
                        help="cdm_node estimate_onsets:=false (report the windows in which "
                             "a contact began on /contact_state only, no samples)")
    parser.add_argument("--cdm-param", action="append", default=[], metavar="NAME:=VALUE",
                        help="a cdm_node parameter for this run (repeatable), e.g. "
                             "refine_min_s:=0.003")
    parser.add_argument("--composition", choices=COMPOSITIONS, default=DEFAULT_COMPOSITION,
                        help="the estimators as separate processes, or dob_node + cdm_node "
                        "in one (composed_node), or all three in one (default "
                        f"{DEFAULT_COMPOSITION})")
    parser.add_argument("--cpu-hogs", type=int, default=0, metavar="N",
                        help="run N busy processes beside the pipeline, as a slower machine "
                             "(the reference workload's slow-down is printed)")


def _slow_down(n_hogs: int) -> list:
    """Start n_hogs CPU hogs (`cdm_ros.speed`) and print how much slower the reference
    workload runs beside them (median of 3 runs each, before and with them)."""
    if n_hogs <= 0:
        return []
    quiet = sorted(reference_workload() for _ in range(3))[1]
    hogs = start_cpu_hogs(n_hogs, _terminate_with_parent)
    time.sleep(0.5)
    loaded = sorted(reference_workload() for _ in range(3))[1]
    print(f"cdm demo: {n_hogs} CPU hogs beside the pipeline: the reference workload takes "
          f"{loaded:.0f} ms instead of {quiet:.0f} ms ({loaded / quiet:.1f}x slower)",
          flush=True)
    return hogs


def run(args: argparse.Namespace) -> int:
    faulthandler.enable()  # a native crash of the parent (seen once under load) shows where
    print("cdm demo: pipeline stages in this checkout")
    missing = []
    for stage in STAGES:
        present, detail = run_stage(stage)
        print(f"  {stage.name:<10} {detail}", flush=True)
        if not present and not (stage.name == "models" and args.model_dir):
            missing.append(stage.name)
    if missing:
        print(f"cdm demo: cannot run the closed loop: missing {', '.join(missing)}",
              flush=True)
        return EXIT_NOT_AVAILABLE
    bag = Path(args.bag) if args.bag else Path("bags") / time.strftime("demo_%Y%m%d_%H%M%S")
    if bag.exists():
        print(f"cdm demo: {bag} exists; rosbag2 needs a new folder", flush=True)
        return 2
    rtf = args.real_time_factor or DEFAULT_REAL_TIME_FACTOR
    cdm_params: dict = {"estimate_onsets": not args.withhold_onsets}
    for item in args.cdm_param:
        name, sep, value = item.partition(":=")
        if not sep or not name:
            print(f"cdm demo: --cdm-param {item!r}: expected NAME:=VALUE", flush=True)
            return 2
        cdm_params[name] = value
    cfg = PipelineConfig(bag=bag, seed=args.seed, real_time_factor=rtf,
                         model_dir=args.model_dir, extra={"cdm": cdm_params},
                         composition=args.composition)
    pipeline = Pipeline(cfg)
    print(f"cdm demo: recording {args.duration:g} s at real-time factor {rtf:g} into {bag}, "
          f"estimators {args.composition} "
          f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}, logs in {cfg.aux})",
          flush=True)
    hogs = _slow_down(args.cpu_hogs)
    try:  # the hogs stop with the live loop, before scoring, however the loop ends
        try:
            pipeline.start()
            print("cdm demo: all nodes up; simulating", flush=True)
            pipeline.run_for(args.duration,
                             progress=lambda s: print(f"cdm demo: {s}", flush=True))
        except RuntimeError as err:
            pipeline.kill_all()
            print(f"cdm demo: startup failed: {err}", flush=True)
            return 1
        except KeyboardInterrupt:
            print("cdm demo: interrupted; stopping", flush=True)
        status = pipeline.stop()
    finally:
        stop_cpu_hogs(hogs)
    print("cdm demo: exit status " + ", ".join(f"{k} {v}" for k, v in status.items()),
          flush=True)
    growth = {name: memory_growth(samples) for name, samples in pipeline.memory.items()}
    if any(g is not None for g in growth.values()):
        print(f"cdm demo: resident memory, {MEMORY_WARMUP_S:g} s in -> end: " + ", ".join(
            f"{name} {g[0]:.1f} -> {g[1]:.1f} MB ({g[2]:+.1f} %)"
            for name, g in growth.items() if g is not None), flush=True)
    failed = {k: v for k, v in status.items() if v != 0}
    if failed or not (bag / "metadata.yaml").is_file():
        print(pipeline.logs(), flush=True)
        if not (bag / "metadata.yaml").is_file():
            print(f"cdm demo: no bag in {bag}", flush=True)
            return 1
    from cdm_ros.eval import score_cli

    print(f"cdm demo: cdm score {bag}", flush=True)
    score_status = score_cli.run(argparse.Namespace(
        bag=str(bag), json=str(cfg.aux / "score.json"), seed=0))
    return 1 if failed or score_status else 0
