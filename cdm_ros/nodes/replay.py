"""``cdm replay``: the estimators run offline on a recording's inputs, into a new bag.

    cdm replay BAG --out BAG2 [--model-dir D] [--variant sdf|nosdf] [--seed S]
               [--no-refine] [--period-samples N]

Reads BAG's /joint_states and /base_ft (a real robot's or the simulator's; joined by
equal header stamps, as dob_node does by default) and runs, as fast as the CPU allows,
what the nodes run online, with their defaults:
- the DOB (`DisturbanceObserver.run`, restarted after a step above 5 ms, as dob_node's
  gap rule): /external_joint_torque, /external_base_wrench and /base_wrench_innovation
  for every sample;
- cdm_node's cycle (`runtime.inference.InferenceRuntime`: window, contact detection,
  CDM engine with the physics refinement) every `--period-samples` samples (16: the
  node's 16 ms period on the sensor clock instead of the wall clock): /contact_samples,
  /contact_markers, /contact_state;
- the QP checker (`runtime.qp_runtime.QPRuntime`) on every cloud: /contact_score.
Every message is stamped with its sample's time (the header stamp of the input); the
bag time of an estimate is that stamp plus the wall time its computation took, as if
it had run online on this machine. /joint_states, /base_ft and /contact_truth (if any)
are copied as recorded. BAG2's metadata holds the published counts, so `cdm score BAG2`
scores it as a live recording. A cut-short BAG is replayed as far as it goes (one
warning with the count recovered).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from rclpy.serialization import serialize_message

from cdm_ros.runtime import topics as T

PERIOD_SAMPLES = 16
"""cdm_node's period (16 ms) in 1 kHz samples."""
COPIED = (T.JOINT_STATES.name, T.BASE_FT.name, T.CONTACT_TRUTH.name)
DOB_OUTPUTS = (T.EXTERNAL_JOINT_TORQUE, T.EXTERNAL_BASE_WRENCH, T.BASE_WRENCH_INNOVATION)
OUTPUTS = (*DOB_OUTPUTS, T.CONTACT_SAMPLES, T.CONTACT_MARKERS, T.CONTACT_STATE,
           T.CONTACT_SCORE)


class ReplayError(Exception):
    """One line for the user."""


def make_engine(model_dir: str | None, variant: str, seed: int, refine: bool):
    """The engine cdm_node builds with its default parameters."""
    from cdm_ros.inference.engine import CDMEngine
    from cdm_ros.inference.model_files import ModelFileError, ModelFiles
    from cdm_ros.nodes.cdm_node import PARAMS

    d = {p.name: p.default for p in PARAMS}
    try:
        files = ModelFiles.open(Path(model_dir) if model_dir else None)
        engine = CDMEngine(files.folder, variant=variant, n_samples=d["n_samples"],
                           ddim_steps=d["ddim_steps"], seed=seed, threads=d["threads"],
                           ddim_tail=tuple(k for k in d["ddim_tail"] if k > 0))
    except (ModelFileError, ValueError) as err:
        raise ReplayError(f"model files: {err}") from None
    if refine:
        from cdm_ros.inference.refinement import Refinement
        from cdm_ros.inference.refining_engine import RefiningEngine

        engine = RefiningEngine(engine, Refinement())
    return engine


class Replay:
    """Writes BAG2 while the estimators run (see the module docstring)."""

    def __init__(self, out: Path, engine, period_samples: int = PERIOD_SAMPLES,
                 seed: int = 0) -> None:
        from cdm_ros.bag.writer import BagWriter
        from cdm_ros.nodes.messages import JointStateBuilder, WrenchBuilder
        from cdm_ros.robot.kinematics import Kinematics
        from cdm_ros.runtime.inference_runtime import InferenceRuntime
        from cdm_ros.runtime.qp_runtime import QPRuntime

        self.writer = BagWriter(out, [*(t for t in T.ALL_TOPICS if t.name in COPIED),
                                      *OUTPUTS])
        self.inference = InferenceRuntime(engine, Kinematics())
        self.qp = QPRuntime(buffer_s=2.0, seed=seed)
        self.qp.warm_up()
        self.period = period_samples
        self.tau_msg, self.wrench_msg = JointStateBuilder(), WrenchBuilder()
        self.published = {t.name: 0 for t in OUTPUTS}

    def _write(self, topic: str, stamp_ns: int, msg) -> None:
        self.writer.write(topic, stamp_ns, serialize_message(msg))
        self.published[topic] += 1

    def sample(self, k: int, stamp_ns: int, q: np.ndarray, w: np.ndarray,
               innovation: np.ndarray) -> None:
        """One DOB output w (13,) and its base F/T innovation (6,) at q (7,): written,
        fed to CDM and the QP history."""
        from cdm_ros.runtime.inference_runtime import TAU, WRENCH, Q

        self._write(T.EXTERNAL_JOINT_TORQUE.name, stamp_ns,
                    self.tau_msg.build(stamp_ns, effort=w[:7]))
        self._write(T.EXTERNAL_BASE_WRENCH.name, stamp_ns,
                    self.wrench_msg.build(stamp_ns, w[7:13]))
        self._write(T.BASE_WRENCH_INNOVATION.name, stamp_ns,
                    self.wrench_msg.build(stamp_ns, innovation))
        for stream, value in ((Q, q), (TAU, w[:7]), (WRENCH, w[7:13])):
            self.inference.add(stream, stamp_ns, value)
            self.qp.add_input(stream, stamp_ns, value)
        self.inference.add_innovation(stamp_ns, innovation)
        if (k + 1) % self.period == 0:
            self.cycle()

    def cycle(self) -> None:
        """cdm_node's on_cycle, then the QP checker on the cloud it made."""
        from std_msgs.msg import Int8

        from cdm_ros.nodes.cdm_node import markers_msg
        from cdm_ros.nodes.messages import cloud_msg
        from cdm_ros.runtime.pointcloud import pack_xyz

        t0 = time.perf_counter()
        result = self.inference.cycle()
        if result.kind == "skip":
            return
        ms = (time.perf_counter() - t0) * 1e3
        self.inference.record_cycle_time(ms, self.period * 1e-3)
        at = result.stamp_ns + round(ms * 1e6)  # the bag time: as if online
        if result.kind in ("none", "onset"):
            state = T.STATE_NONE if result.kind == "none" else T.STATE_SINGLE_CONTACT
            self._write(T.CONTACT_STATE.name, at, Int8(data=state))
            self._write(T.CONTACT_MARKERS.name, at, markers_msg(result.stamp_ns, None))
            return
        est = result.estimate
        self._write(T.CONTACT_SAMPLES.name, at,
                    cloud_msg(result.stamp_ns, pack_xyz(est.samples_base)))
        self._write(T.CONTACT_MARKERS.name, at, markers_msg(result.stamp_ns,
                                                            est.centers_base))
        self._write(T.CONTACT_STATE.name, at, Int8(data=int(est.n_contacts)))
        self.qp.add_samples(result.stamp_ns, est.samples_base)
        self.qp.add_markers(result.stamp_ns, len(est.centers_base))
        self._score(at)

    def _score(self, at_ns: int) -> None:
        from cdm_ros.nodes.messages import diagnostic_array, diagnostic_status
        from cdm_ros.runtime.qp_runtime import report

        for req in self.qp.ready_requests():
            t0 = time.perf_counter()
            scored = self.qp.score(req)
            statuses = [diagnostic_status(name, values, 0, "", "kinova_gen3")
                        for name, values in report(scored)]
            at_ns += round((time.perf_counter() - t0) * 1e9)
            self._write(T.CONTACT_SCORE.name, at_ns,
                        diagnostic_array(req.stamp_ns, statuses, T.BASE_FRAME))

    def close(self) -> None:
        """Metadata: the published counts per node, cdm's final statistics."""
        pub = self.published
        dob = {t.name: pub[t.name] for t in DOB_OUTPUTS}
        cdm = {k: pub[k] for k in (T.CONTACT_SAMPLES.name, T.CONTACT_MARKERS.name,
                                   T.CONTACT_STATE.name)}
        self.writer.close(published={
            T.DOB_NODE: {"node": T.DOB_NODE, "published": dob},
            T.CDM_NODE: {"node": T.CDM_NODE, "published": cdm,
                         "final": self.inference.diagnostics()},
            T.QP_CHECKER_NODE: {"node": T.QP_CHECKER_NODE,
                                "published": {T.CONTACT_SCORE.name: pub[
                                    T.CONTACT_SCORE.name]}}})


def copy_inputs(reader, writer) -> int:
    """/joint_states, /base_ft and /contact_truth as recorded (bag times kept)."""
    n = 0
    for m in reader.messages([t for t in COPIED if t in writer.connections]):
        msgtype = writer.connections[m.topic].msgtype
        writer.write(m.topic, m.timestamp_ns, reader.typestore.serialize_cdr(m.msg, msgtype))
        n += 1
    return n


def replay(bag: str | Path, out: str | Path, engine, period_samples: int = PERIOD_SAMPLES,
           seed: int = 0, progress: bool = True) -> dict[str, int]:
    """BAG -> BAG2 (module docstring); returns the published counts."""
    from cdm_ros.bag.calibrate import base_innovations, read_inputs, residuals
    from cdm_ros.bag.reader import BagReader

    inputs = read_inputs(bag)
    w, _ = residuals(inputs, 100.0, 100.0, 1e-3)
    innovations = base_innovations(inputs, w)
    out = Path(out)
    if out.exists():
        raise ReplayError(f"{out}: exists (rosbag2 needs a new folder)")
    rep = Replay(out, engine, period_samples, seed)
    try:
        with BagReader(bag) as reader:
            copied = copy_inputs(reader, rep.writer)
        t0 = time.perf_counter()
        for k, stamp in enumerate(inputs.stamps.tolist()):
            rep.sample(k, stamp, inputs.q[k], w[k], innovations[k])
            if progress and (k + 1) % 1000 == 0:
                print(f"  {(k + 1) / 1000:.0f} s of {len(w) / 1000:.1f} s replayed "
                      f"({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    finally:
        rep.close()
    return {"copied": copied, **rep.published}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 folder with /joint_states and /base_ft")
    parser.add_argument("--out", required=True, help="new rosbag2 folder to write")
    parser.add_argument("--model-dir", default=None, help="exported model folder")
    parser.add_argument("--variant", default="sdf", choices=("sdf", "nosdf"))
    parser.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
    parser.add_argument("--no-refine", action="store_true",
                        help="no physics refinement of the samples")
    parser.add_argument("--period-samples", type=int, default=PERIOD_SAMPLES,
                        help="samples between CDM cycles (default 16: 16 ms at 1 kHz)")


def run(args: argparse.Namespace) -> int:
    from cdm_ros.bag.calibrate import CalibrationError
    from cdm_ros.bag.reader import BagError, truncation_reported

    if args.period_samples < 1:
        print("cdm replay: --period-samples must be >= 1", file=sys.stderr)
        return 1
    if Path(args.out).exists():
        print(f"cdm replay: {args.out}: exists (rosbag2 needs a new folder)",
              file=sys.stderr)
        return 1
    try:
        engine = make_engine(args.model_dir, args.variant, args.seed, not args.no_refine)
        with truncation_reported("cdm replay"):
            counts = replay(args.bag, args.out, engine, args.period_samples, args.seed)
    except (BagError, CalibrationError, ReplayError) as err:
        print(f"cdm replay: {err}", file=sys.stderr)
        return 1
    print(f"cdm replay: wrote {args.out}: " + ", ".join(f"{k} {v}" for k, v in
                                                        counts.items()))
    return 0
