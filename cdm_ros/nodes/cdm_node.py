"""CDM inference: the DOB window -> /contact_samples, /contact_markers, /contact_state.

Thin adapter over `cdm_ros.runtime.inference_runtime.InferenceRuntime` and
`cdm_ros.inference.engine.CDMEngine` (the paper's Algorithm 2):
- /joint_states (q), /external_joint_torque (tau_ext) and /external_base_wrench (F_ext,
  T_ext), and with `use_base_innovation` (default) dob_node's /base_wrench_innovation,
  are validated and joined by stamp into the 60-sample window;
- every `period_s` (16 ms, wall clock) one cycle: no full new window -> nothing is
  published (a skipped cycle, counted by reason); no contact in the window
  (`cdm_ros.runtime.contact_detection`) -> /contact_state 0 and a DELETEALL marker,
  history reset; contact -> /contact_samples (64 points), /contact_markers (one SPHERE
  per k-means centre), /contact_state (1 or 2). All stamped with the observation time
  (the stamp of the window's last sample);
- /diagnostics (1 Hz): inference latency last/p50/p99, deadline misses (a cycle whose
  inference + publishing took longer than period_s), counts, skipped cycles by reason;
  level WARN/STALE when an input is silent (`cdm_ros.runtime.watchdog`: no valid
  message on a subscribed topic for longer than input_timeout_s -> WARN, longer than
  input_stale_timeout_s -> STALE, naming the topic; also before anything arrived), and
  reported as soon as a cycle sees the level worsen, not only at the next 1 Hz report;
  level WARN, saying so, in a report after stream gaps, unpaired inputs or source
  restarts grew (`GrowthCheck`), and after rejected inputs.
Inputs are rejected (dropped, counted in `rejected.<reason>`, throttled warning) when
malformed, out of order, beyond physical bounds (`out_of_bounds`), or when their joined
sample is not one sample period after the previous one (`spacing_short`: dropped;
`spacing_long`: the window starts again from it). A source restart (stamps jumping back
by more than 1 s) empties the window and is counted (`source_restarts`). So does a gap
(a step longer than gap_threshold_s: `stream_gaps`), with a throttled warning naming the
stamp the window starts again from.
Inputs are taken by the executor (one thread); the ROS timer only wakes an inference
thread, which runs the cycle and publishes (onnxruntime releases the GIL), so a long
inference does not hold the input queue. Every timer tick (a due cycle) is accounted
for (`cdm_ros.runtime.ticks.TickLatch`): served, late (served right after a cycle that
overran) or merged (a tick already waited; `merged_ticks`), and each served cycle
publishes or is skipped with a reason.

Parameters: the `PARAMS` table below (types, ranges, defaults, descriptions), plus
count_file and input_reliability (`common.COMMON`); `--help` prints them, and
config/cdm_ros.yaml and msg_conventions.md document them.
A missing or corrupt model file stops the node at startup with exit status 1 and a
message naming the file.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from geometry_msgs.msg import WrenchStamped
from rclpy.duration import Duration
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import Int8
from visualization_msgs.msg import Marker, MarkerArray

from cdm_ros.constants import (
    DDIM_STEPS,
    DDIM_TAIL,
    DEVICES,
    FORCE_PRIOR_N_PER_S,
    LOOP_PERIOD_S,
    N_SAMPLES,
    PAIR_SEARCH,
    REFINE_MIN_S,
)
from cdm_ros.nodes.common import BaseNode, StartupError, input_batch_param, run_node
from cdm_ros.nodes.messages import (
    JointStateBuilder,
    RawReader,
    WrenchBuilder,
    cloud_msg,
    stamp_msg,
)
from cdm_ros.nodes.params import INT32_MAX, Param, check_unique
from cdm_ros.runtime import topics as T
from cdm_ros.runtime.contact_detection import DEFAULT_DETECTOR, ContactDetector
from cdm_ros.runtime.pointcloud import pack_xyz
from cdm_ros.runtime.stats import ReasonCounter
from cdm_ros.runtime.ticks import TickLatch
from cdm_ros.runtime.validation import (
    DEFAULT_JOINT_TORQUE_FACTOR,
    DEFAULT_MAX_FORCE_N,
    DEFAULT_MAX_TORQUE_NM,
    InputRejected,
    JointStateReader,
    PhysicalBounds,
    StreamClocks,
    header_stamp_ns,
    read_wrench,
)
from cdm_ros.runtime.watchdog import (
    DEFAULT_INPUT_TIMEOUT_S,
    DEFAULT_STALE_TIMEOUT_S,
    GrowthCheck,
    InputWatchdog,
    worst,
)
from cdm_ros.runtime.window import DEFAULT_PERIOD_TOLERANCE, DEFAULT_SAMPLE_PERIOD_S
from cdm_ros.sensor_noise import DEFAULT_NOISE, SensorNoise

if TYPE_CHECKING:
    from cdm_ros.runtime.observer import ObserverOutput

NODE_NAME = T.CDM_NODE
MARKER_NS = "cdm_contacts"
CYCLE_MARGIN_S = 0.002
"""Kept from the period for publishing when cycle_budget_s is 0 (the default); what the
refinement still does after its budget stopped it runs into the margin (up to ~3.5 ms
at p99 on the development machine: docs/eval/settings.md#cycle-budget)."""
INPUT_TOPICS = tuple(t.name for t in T.CDM_INPUTS)
"""The 1 kHz inputs, watched for stalls (a linked node's `on_dob_output` feeds all
three); /base_wrench_innovation, optional, is not watched."""
MARKER_DIAMETER_M = 0.03
MARKER_LIFETIME_S = 0.5
MARKER_COLORS = ((0.9, 0.1, 0.1), (0.1, 0.3, 0.9))
"""Contact 1 red, contact 2 blue."""


def make_engine(node: BaseNode, model_dir: str, variant: str, seed: int, n_samples: int,
                ddim_steps: int, threads: int, refine: bool, ddim_tail: tuple[int, ...],
                noise: SensorNoise = DEFAULT_NOISE, device: str = "cpu",
                levers: dict | None = None, refine_min_s: float = REFINE_MIN_S):
    """CDMEngine for the parameters (refined with residuals weighted by `noise`, and
    `levers`: keyword arguments of Refinement); StartupError naming the file when a
    model is bad."""
    levers = levers or {}
    from cdm_ros.inference.model_files import ModelFileError, ModelFiles

    try:
        files = ModelFiles.open(Path(model_dir) if model_dir else None)
        from cdm_ros.inference.engine import CDMEngine

        engine = CDMEngine(files.folder, variant=variant, n_samples=n_samples,
                           ddim_steps=ddim_steps, seed=seed, threads=threads,
                           ddim_tail=ddim_tail, device=device)
        if engine.device_note:
            node.get_logger().warning(engine.device_note)
        if refine:
            from cdm_ros.inference.refinement import Refinement
            from cdm_ros.inference.refining_engine import RefiningEngine

            engine = RefiningEngine(engine, Refinement(noise=noise, **levers),
                                    refine_min_s=refine_min_s)
    except ModelFileError as err:
        raise StartupError(f"model files: {err}") from err
    except ValueError as err:
        raise StartupError(str(err)) from err
    node.get_logger().info(f"models loaded from {files.folder} (variant {variant}, "
                           f"onnxruntime {', '.join(engine_providers(engine))})")
    if refine:
        r = engine.refinement
        prior = ("off" if r.force_prior_n_per_s is None
                 else f"{r.force_prior_n_per_s:g} N/s")
        node.get_logger().info(
            f"refinement: force prior {prior}, pair search {r.second.pair_search}, count check "
            f"{'on' if r.single_residual_max is not None else 'off'}")
    return engine


def joint_noise(every_joint_nm: float, per_joint_nm: list[float]
                ) -> float | tuple[float, ...]:
    """The joint torque sigma(s) for SensorNoise: the 7 per-joint values when given (all
    positive), else the one value; StartupError for a wrong count or a mix of zeros."""
    if not any(per_joint_nm):
        return every_joint_nm
    if len(per_joint_nm) != 7 or min(per_joint_nm) <= 0:
        raise StartupError("joint_torque_noise_per_joint_nm needs 7 values > 0 (or all 0), "
                           f"got {list(per_joint_nm)}")
    return tuple(float(v) for v in per_joint_nm)


def engine_providers(engine) -> list[str]:
    """The onnxruntime providers of a CDMEngine or of the one a RefiningEngine wraps."""
    return list(getattr(engine, "engine", engine).providers)


def markers_msg(stamp_ns: int, centers_base) -> MarkerArray:
    """One SPHERE per centre (ids 0..n-1), DELETE of the unused id; DELETEALL if none."""
    stamp = stamp_msg(stamp_ns)
    out = MarkerArray()
    if centers_base is None or len(centers_base) == 0:
        m = Marker(action=Marker.DELETEALL, ns=MARKER_NS)
        m.header.stamp, m.header.frame_id = stamp, T.BASE_FRAME
        out.markers = [m]
        return out
    markers = []
    for i, c in enumerate(centers_base):
        m = Marker(ns=MARKER_NS, id=i, type=Marker.SPHERE, action=Marker.ADD)
        m.header.stamp, m.header.frame_id = stamp, T.BASE_FRAME
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in c)
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = MARKER_DIAMETER_M
        r, g, b = MARKER_COLORS[i % len(MARKER_COLORS)]
        m.color.r, m.color.g, m.color.b, m.color.a = r, g, b, 1.0
        m.lifetime = Duration(seconds=MARKER_LIFETIME_S).to_msg()
        markers.append(m)
    for i in range(len(centers_base), 2):  # a centre that disappeared
        m = Marker(ns=MARKER_NS, id=i, action=Marker.DELETE)
        m.header.stamp, m.header.frame_id = stamp, T.BASE_FRAME
        markers.append(m)
    out.markers = markers
    return out


PARAMS = check_unique((
    input_batch_param(0.002),
    Param("model_dir", "", "Exported model folder ('' = the default search: "
          "$CDM_MODELS_DIR, the package share, the checkout's models/)."),
    Param("variant", "sdf", "Denoiser variant: sdf (the paper's CDM) or nosdf (the "
          "ablation without the pointwise SDF FiLM).", choices=("sdf", "nosdf")),
    Param("seed", 0, "Seed of the sampler.", low=0, high=INT32_MAX),
    Param("period_s", LOOP_PERIOD_S, "Inference period (wall clock).", "s", 0.001, 1.0),
    Param("cycle_budget_s", 0.0, "Time a cycle may spend up to the refined estimate; the "
          "refinement stops iterating at it and the cycle counts as degraded "
          "(degraded_cycles); 0 = period_s - CYCLE_MARGIN_S (2 ms, kept for publishing).",
          "s", 0.0, 1.0),
    Param("refine_min_s", REFINE_MIN_S, "Least time the budget must leave after the "
          "inference for the refinement to start; with less the cycle publishes the raw "
          "samples (degraded_cycles, unrefined_cycles). 0 = the refinement always runs: "
          "a strict deadline costs dual contacts about twice their error.", "s", 0.0, 1.0),
    Param("refine", True, "Physics refinement of the samples (when the engine offers it)."),
    Param("force_prior_n_per_s", FORCE_PRIOR_N_PER_S, "Growth of a remembered contact "
          "force's standard deviation: the force prior of dual estimates after a single "
          "contact; 0 = off.", unit="N/s", low=0.0, high=1000.0),
    Param("pair_search", PAIR_SEARCH, "Samples tried as the first contact of a dual "
          "estimate without history (the pair search of the refinement; 0 = off: the "
          "k-means pairing, cheaper).", low=0, high=N_SAMPLES),
    Param("publish_inputs", True, "Publish what each cloud was estimated from, stamped like "
          "it: /contact_inputs/joint_state (q, tau_ext) and /contact_inputs/base_wrench, so "
          "qp_checker_node inputs:=cdm scores without 1 kHz subscriptions."),
    Param("count_check", True, "The residuals check the classifier's contact count (a "
          "single contact that cannot explain the wrench is refined as two; two that one "
          "contact explains are published as one, unless its force jumped from the "
          "remembered one's; a tracked pair stays two while it explains the wrench "
          "better)."),
    Param("use_base_innovation", True, "Join dob_node's /base_wrench_innovation into the "
          "window where it comes: a contact that began at the newest sample, which the DOB "
          "does not show yet, is counted (false: not subscribed)."),
    Param("estimate_onsets", True, "Estimate the windows in which a contact began too "
          "(false: report them on /contact_state only, for models not trained on them)."),
    Param("n_samples", N_SAMPLES, "Samples per inference (n_p).", low=2, high=1024),
    Param("ddim_steps", DDIM_STEPS, "Uniform DDIM steps.", low=1, high=1000),
    # An integer array: ROS cannot type an empty list, so [0] stands for "none".
    Param("ddim_tail", tuple(DDIM_TAIL), "Low-noise DDIM steps after the uniform ones, "
          "descending, below the last uniform step; [0] = none (the paper's sampler).",
          low=0, high=999),
    Param("threads", 1, "onnxruntime threads per network.", low=1, high=64),
    Param("device", "cpu", "Where the networks run: cpu, or cuda (onnxruntime's CUDA "
          "provider; falls back to the CPU with one warning where it is not available).",
          choices=DEVICES),
    Param("pair_tolerance_s", 0.0, "Largest stamp difference of the inputs joined into "
          "one sample.", "s", 0.0, 0.5),
    Param("gap_threshold_s", 0.005, "A larger step between samples empties the window.",
          "s", 1e-5, 10.0),
    Param("joint_torque_noise_nm", DEFAULT_NOISE.joint_torque_nm, "Std of each joint "
          "torque sensor (default: the simulated Gen3's; set your robot's).", "N m",
          1e-4, 100.0),
    Param("joint_torque_noise_per_joint_nm", (0.0,) * 7, "Std of each joint torque sensor, "
          "joint_1..joint_7 (`cdm calibrate` estimates them); all 0 = "
          "joint_torque_noise_nm on every joint.", "N m", 0.0, 100.0),
    Param("base_force_noise_n", DEFAULT_NOISE.base_force_n, "Std of each force axis of "
          "the base F/T sensor (default: the simulated ATI Mini85's resolution).", "N",
          1e-4, 1000.0),
    Param("base_torque_noise_nm", DEFAULT_NOISE.base_torque_nm, "Std of each torque axis "
          "of the base F/T sensor (default: the simulated ATI Mini85's resolution).",
          "N m", 1e-5, 100.0),
    Param("contact_force_threshold_n", DEFAULT_DETECTOR.force_threshold_n, "Contact when "
          "|F_ext| >= this.", "N", 0.0, 10000.0,
          default_note="from the noise parameters: 10 sigma of the DOB's output"),
    Param("contact_torque_threshold_nm", DEFAULT_DETECTOR.torque_threshold_nm, "Contact "
          "when any |tau_ext_j| >= this.", "N m", 0.0, 1000.0,
          default_note="from the noise parameters: 10 sigma of the DOB's output"),
    Param("input_timeout_s", DEFAULT_INPUT_TIMEOUT_S, "An input topic without a valid "
          "message for longer (wall clock): /diagnostics WARN.", "s", 0.001, 3600.0),
    Param("input_stale_timeout_s", DEFAULT_STALE_TIMEOUT_S, "An input topic without a "
          "valid message for longer: /diagnostics STALE (>= input_timeout_s).", "s",
          0.001, 3600.0),
    Param("sample_period_s", DEFAULT_SAMPLE_PERIOD_S, "Sensor period: joined samples "
          "must be this far apart.", "s", 1e-5, 1.0),
    Param("sample_period_tolerance", DEFAULT_PERIOD_TOLERANCE, "Accepted deviation of a "
          "step between samples from sample_period_s, as a fraction of it.", "", 0.0,
          0.49),
    Param("max_joint_torque_factor", DEFAULT_JOINT_TORQUE_FACTOR, "Largest |tau_ext_j| "
          "accepted, as a multiple of joint j's actuator limit.", "", 0.01, 100.0),
    Param("max_base_force_n", DEFAULT_MAX_FORCE_N, "Largest |F_ext| of "
          "/external_base_wrench accepted.", "N", 0.1, 1e6),
    Param("max_base_torque_nm", DEFAULT_MAX_TORQUE_NM, "Largest |T_ext| of "
          "/external_base_wrench accepted.", "N m", 0.01, 1e5),
))
"""cdm_node's parameters (plus `common.COMMON`)."""


class CdmInferenceNode(BaseNode):
    PARAMS = PARAMS

    def __init__(self, linked: bool = False) -> None:
        """linked: the DOB runs in the same process and hands every estimate to
        `on_dob_output` (`composed_node`): no subscriptions to the three 1 kHz topics."""
        super().__init__(NODE_NAME)
        from cdm_ros.robot.kinematics import Kinematics
        from cdm_ros.runtime.inference_runtime import TAU, WRENCH, InferenceRuntime, Q

        self.Q, self.TAU, self.WRENCH = Q, TAU, WRENCH
        self.use_innovation = self.param("use_base_innovation")
        self.period_s = self.param("period_s")
        tolerance, gap = self.param("pair_tolerance_s"), self.param("gap_threshold_s")
        input_timeout = self.param("input_timeout_s")
        stale_timeout = self.param("input_stale_timeout_s")
        if input_timeout > stale_timeout:
            raise StartupError("need input_timeout_s <= input_stale_timeout_s, got "
                               f"{input_timeout:g}, {stale_timeout:g}")
        period, period_tolerance = self.param("sample_period_s"), self.param(
            "sample_period_tolerance")
        self.bounds = PhysicalBounds.for_gen3(self.param("max_joint_torque_factor"),
                                              self.param("max_base_force_n"),
                                              self.param("max_base_torque_nm"))
        noise = SensorNoise(joint_noise(self.param("joint_torque_noise_nm"),
                                        self.param("joint_torque_noise_per_joint_nm")),
                            self.param("base_force_noise_n"),
                            self.param("base_torque_noise_nm"))
        detector = self._detector_parameters(noise, period)
        estimate_onsets = self.param("estimate_onsets")
        engine = self._engine(noise)
        budget = self.param("cycle_budget_s") or max(self.period_s - CYCLE_MARGIN_S,
                                                     0.5 * self.period_s)
        self.runtime = InferenceRuntime(engine, Kinematics(), detector,
                                        round(tolerance * 1e9), gap, estimate_onsets,
                                        period, period_tolerance, budget)
        self.rejected = ReasonCounter()
        self.joints = JointStateReader()
        self.clocks = StreamClocks((Q, TAU, WRENCH))
        self.watchdog = InputWatchdog(
            INPUT_TOPICS, input_timeout, stale_timeout, time.monotonic())
        self.loss = GrowthCheck({"stream_gaps": "stream gap", "unpaired_inputs":
                                 "unpaired input", "source_restarts": "source restart"})
        self.pub_samples = self.publisher(PointCloud2, T.CONTACT_SAMPLES)
        self.pub_markers = self.publisher(MarkerArray, T.CONTACT_MARKERS)
        self.pub_state = self.publisher(Int8, T.CONTACT_STATE)
        self.pub_inputs = None
        if self.param("publish_inputs"):
            self.inputs_joints, self.inputs_wrench = JointStateBuilder(), WrenchBuilder()
            self.pub_inputs = (self.publisher(JointState, T.CONTACT_INPUT_JOINTS),
                               self.publisher(WrenchStamped, T.CONTACT_INPUT_WRENCH))
        if not linked:  # the 1 kHz inputs as CDR bytes (runtime.cdr): no message objects
            self.read_q, self.read_tau = RawReader(JointState), RawReader(JointState)
            self.read_wrench = RawReader(WrenchStamped)
            self.subscribe(JointState, T.JOINT_STATES, self.on_joint_state, raw=True)
            self.subscribe(JointState, T.EXTERNAL_JOINT_TORQUE, self.on_tau_ext, raw=True)
            self.subscribe(WrenchStamped, T.EXTERNAL_BASE_WRENCH, self.on_base_wrench,
                           raw=True)
            if self.use_innovation:  # optional: without it newest_onset does not act
                self.read_innovation = RawReader(WrenchStamped)
                self.subscribe(WrenchStamped, T.BASE_WRENCH_INNOVATION, self.on_innovation,
                               raw=True)
        self.ticks = TickLatch()
        self._worker_stop = threading.Event()
        self._worker = threading.Thread(target=self._work, name="cdm_inference", daemon=True)
        self._worker.start()
        self.timer = self.create_timer(self.period_s, self.on_tick)

    def _engine(self, noise: SensorNoise):
        """The sampler's parameters, then the engine (models loaded: the slow part)."""
        ddim_tail = tuple(k for k in self.param("ddim_tail") if k > 0)
        return make_engine(self, self.param("model_dir"), self.param("variant"),
                           self.param("seed"), self.param("n_samples"),
                           self.param("ddim_steps"), self.param("threads"),
                           self.param("refine"), ddim_tail, noise, self.param("device"),
                           self._levers(), self.param("refine_min_s"))

    def _levers(self) -> dict:
        """Refinement's dual-contact levers from the parameters (others: defaults)."""
        from cdm_ros.inference.refinement import count_check_settings

        rate = self.param("force_prior_n_per_s")
        return {"force_prior_n_per_s": rate if rate > 0 else None,
                "pair_search": self.param("pair_search"),
                **count_check_settings(self.param("count_check"))}

    def _detector_parameters(self, noise: SensorNoise, sample_period_s: float
                             ) -> ContactDetector:
        """The contact thresholds; by default 10 sigma of the DOB's output noise for
        these sensors (`ContactDetector.from_noise`)."""
        default = ContactDetector.from_noise(noise, dt=sample_period_s)
        return ContactDetector(
            self.param("contact_force_threshold_n", default.force_threshold_n),
            self.param("contact_torque_threshold_nm", default.torque_threshold_nm))

    # -- inputs
    def _reject(self, topic: str, err: InputRejected) -> None:
        self.rejected[err.reason] += 1
        self.warn_throttled(f"{topic} {err.reason}", f"{topic}: dropped ({err.reason}): {err}")

    def _add(self, topic: str, stream: int, data: bytes, decode: RawReader, read) -> None:
        try:  # content first: a rejected message leaves the stream's state alone
            msg = decode(data)
            value = read(msg)
            stamp = header_stamp_ns(msg)
            if self.clocks.check(stream, stamp):
                self.get_logger().warning(f"{topic}: stamps jumped back: source restarted")
                self.runtime.restart()
            refused = self.runtime.add(stream, stamp, value)
        except InputRejected as err:
            self._reject(topic, err)
            return
        self.watchdog.feed(topic, time.monotonic())  # only valid input keeps it quiet
        self._report_joined(refused)

    def _report_joined(self, refused: list[InputRejected]) -> None:
        for err in refused:  # the joined sample this message completed, not the message
            self._reject("joined inputs", err)
        for stamp_ns, step_ns in self.runtime.pop_gaps():
            self.warn_throttled("stream gap", f"joined inputs: no sample for {step_ns / 1e6:.1f}"
                                f" ms before stamp {stamp_ns} ns: the window starts again"
                                " from it")

    def on_joint_state(self, data: bytes) -> None:
        self._add(T.JOINT_STATES.name, self.Q, data, self.read_q,
                  lambda m: self.joints.read(m, ("position",))[0])

    def on_tau_ext(self, data: bytes) -> None:
        self._add(T.EXTERNAL_JOINT_TORQUE.name, self.TAU, data, self.read_tau,
                  lambda m: self.bounds.check_joint_torque(self.joints.read(m, ("effort",))[0]))

    def on_base_wrench(self, data: bytes) -> None:
        self._add(T.EXTERNAL_BASE_WRENCH.name, self.WRENCH, data, self.read_wrench,
                  lambda m: self.bounds.check_wrench(read_wrench(m)))

    def on_innovation(self, data: bytes) -> None:
        try:
            msg = self.read_innovation(data)
            self.runtime.add_innovation(header_stamp_ns(msg), read_wrench(msg))
        except InputRejected as err:
            self._reject(T.BASE_WRENCH_INNOVATION.name, err)

    def on_dob_output(self, out: ObserverOutput) -> None:
        """One DOB estimate handed over in the same process (`composed_node`, in the
        executor's thread): what the 1 kHz subscriptions would deliver for its stamp
        (q, tau_ext, the base wrench, its innovation), checked the same way, without DDS."""
        try:
            tau = self.bounds.check_joint_torque(out.wrench[:7])
            wrench = self.bounds.check_wrench(out.wrench[7:13])
            if self.clocks.check(self.Q, out.stamp_ns):
                self.get_logger().warning("DOB estimates: stamps jumped back: source "
                                          "restarted")
                self.runtime.restart()
            innovation = out.innovation if self.use_innovation else None
            refused = self.runtime.add_joined(out.stamp_ns, out.q, tau, wrench, innovation)
        except InputRejected as err:
            self._reject("DOB estimates", err)
            return
        now = time.monotonic()
        for topic in INPUT_TOPICS:
            self.watchdog.feed(topic, now)
        self._report_joined(refused)

    # -- the 16 ms cycle
    def on_tick(self) -> None:
        self.ticks.tick()
        # A stall is reported when it is seen, not at the next 1 Hz report (a few
        # comparisons per tick; it publishes only when the level gets worse).
        self.publish_diagnostics_if_worse(self.watchdog.level_at(time.monotonic()))

    def _work(self) -> None:
        while not self._worker_stop.is_set():
            if not self.ticks.wait(timeout_s=0.1):
                continue
            try:
                self.on_cycle()
            except Exception as err:  # report and keep the thread alive
                self.warn_throttled("cycle_error", f"cycle failed: {err!r}")
            finally:
                self.ticks.done()

    def finish(self) -> None:
        self.destroy_timer(self.timer)
        self._worker_stop.set()
        self._worker.join(timeout=5.0)
        super().finish()

    def on_cycle(self) -> None:
        t0 = time.perf_counter()
        result = self.runtime.cycle(t0)
        if result.kind == "skip":
            if result.reason in ("invalid_observation", "engine_error"):
                self.warn_throttled(result.reason,
                                    f"cycle skipped ({result.reason}): {result.detail}")
            return
        if result.kind in ("none", "onset"):  # onset: a contact, no estimate yet
            state = T.STATE_NONE if result.kind == "none" else T.STATE_SINGLE_CONTACT
            self.pub_state.publish(Int8(data=state))
            self.pub_markers.publish(markers_msg(result.stamp_ns, None))
        else:
            est = result.estimate
            if self.pub_inputs is not None:  # before the cloud: a scorer finds them first
                q, w_ext = result.inputs
                self.pub_inputs[0].publish(self.inputs_joints.build(result.stamp_ns, q,
                                                                    effort=w_ext[:7]))
                self.pub_inputs[1].publish(self.inputs_wrench.build(result.stamp_ns,
                                                                    w_ext[7:13]))
            self.pub_samples.publish(cloud_msg(result.stamp_ns, pack_xyz(est.samples_base)))
            self.pub_markers.publish(markers_msg(result.stamp_ns, est.centers_base))
            self.pub_state.publish(Int8(data=int(est.n_contacts)))
        ms = (time.perf_counter() - t0) * 1e3
        if self.runtime.record_cycle_time(ms, self.period_s):
            self.warn_throttled("deadline", f"deadline missed: cycle took {ms:.1f} ms > "
                                f"{self.period_s * 1e3:.0f} ms")

    def diagnostic_values(self):
        values = {**self.runtime.diagnostics(), **self.ticks.counts(),
                  "unrefined_cycles": getattr(self.runtime.engine, "unrefined", 0)}
        level, message, values = self.with_rejections(values, self.rejected)
        stall = self.watchdog.report(time.monotonic())
        values["stalls"] = stall.stalls
        for topic, age in stall.ages_s.items():
            values[f"input_age_s{topic}"] = float("nan") if age is None else age
        loss = self.loss.report(values)  # lost data is a WARN, not only a counter
        level, message = worst([(level, message), loss, (stall.level, stall.message)])
        return level, message, values


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(CdmInferenceNode, NODE_NAME, args))


if __name__ == "__main__":
    main()
