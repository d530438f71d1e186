"""``cdm calibrate``: the sensors' noise and the F/T bias from a robot's own recording.

    cdm calibrate BAG [--json F] [--yaml F] [--gain-joint K] [--gain-base K]

Reads the recorded inputs (/joint_states: q rad, qd rad/s, effort = measured link-side
joint torques N m; /base_ft: the mount's wrench on base_link [N, N m], frame base_link),
joins them by header stamp, and runs the project's disturbance observer
(`cdm_ros.estimation.dob.DisturbanceObserver.run`, what dob_node runs online) over each
gap-free run of samples. Only the samples in which no contact is detected are used
(`cdm_ros.runtime.contact_detection.ContactDetector` on the DOB's residual, never the
truth), less a margin of `MARGIN_TIME_CONSTANTS` observer time constants around each
detection and after each (re)start of the observer, where the residual is still a
contact's or the start's transient.

From the residual r (13,) = [tau_ext (7) N m, F_ext (3) N, T_ext (3) N m] on those
samples:
- F/T bias (6,) [N, N m], in base_link at the base origin: the observer's base channels
  converge to F_ext - b for a reading W_mount + b (dh/dt = W_mount + W_gravity + F_ext),
  so b = -mean(r_base) with no contact. (A model error of the arm's mass or CoM appears
  here too: the bias is what makes the residual zero at rest.)
- sensor sigma: the observer is, per channel, the first-order filter
  r[n+1] = (1 - a) r[n] - a e[n], a = K dt, of the white sensor noise e (std sigma;
  derived from the recursions in DisturbanceObserver.run), whose stationary output has
  var(r) = a^2 sigma^2 / (1 - (1 - a)^2) = sigma^2 a / (2 - a). So
  sigma = std(r) / sqrt(a / (2 - a)) (`contact_detection.observer_noise_gain`; 0.224
  for K = 100 1/s at 1 kHz). std(r) is taken about each stretch's own mean, so a slowly
  varying model error counts as little as possible; what remains of it makes the
  estimate a little high (conservative: the simulator's residual is 1.1-1.2 times the
  filtered noise's).
Force and torque sigma are pooled over the three axes (root mean square), as cdm_node's
parameters are per axis.

Detection uses thresholds from an assumed noise (cdm_node's defaults) in a first pass,
then again from the noise estimated by that pass and the bias-corrected residual (two
passes in all), so a robot noisier than the defaults is not all "contact".

Output: JSON with keys joint_torque_sigma (7, N m), base_force_sigma (N),
base_torque_sigma (N m), base_ft_bias (6, [N, N m]) and the counts used; a parameter
file in config/cdm_ros.yaml's format: cdm_node's joint_torque_noise_per_joint_nm (and
joint_torque_noise_nm, the largest of them, for a node without per-joint values),
base_force_noise_n, base_torque_noise_nm, and dob_node's base_ft_bias (the reading's
offset above the true wrench, which dob_node subtracts).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cdm_ros.files import write_json_atomic
from cdm_ros.runtime import topics as T

MARGIN_TIME_CONSTANTS = 5.0
"""Samples within this many observer time constants (1/K) of a detected contact or of
the observer's (re)start are not used (exp(-5) < 1 % of a transient remains)."""
MIN_SAMPLES = 200
"""Fewest contact-free samples for an estimate (0.2 s at 1 kHz)."""
DEFAULT_GAP_S = 0.005
"""A larger step between joined samples starts a new run (dob_node's gap_threshold_s)."""


class CalibrationError(Exception):
    """The bag cannot be calibrated from: a one-line message."""


@dataclass(frozen=True)
class Inputs:
    """Joined samples: stamps (S,) ns; q, qd, tau (S, 7); wrench_mount (S, 6)."""

    stamps: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    wrench_mount: np.ndarray


def read_inputs(bag: str | Path, ft_frame_id: str = T.BASE_FRAME) -> Inputs:
    """The bag's /joint_states and /base_ft joined by identical header stamp (sorted)."""
    from cdm_ros.bag.reader import BagReader
    from cdm_ros.runtime.validation import (
        InputRejected,
        JointStateReader,
        header_stamp_ns,
        read_wrench,
    )

    joints: dict[int, tuple[np.ndarray, ...]] = {}
    ft: dict[int, np.ndarray] = {}
    reader_j = JointStateReader()
    with BagReader(bag) as reader:
        for m in reader.messages([T.JOINT_STATES.name, T.BASE_FT.name]):
            try:
                stamp = header_stamp_ns(m.msg)
                if m.topic == T.JOINT_STATES.name:
                    joints[stamp] = reader_j.read(m.msg)
                else:
                    ft[stamp] = read_wrench(m.msg, ft_frame_id)
            except InputRejected as err:
                raise CalibrationError(f"{bag}: a {m.topic} message cannot be used "
                                       f"({err})") from None
    stamps = np.array(sorted(set(joints) & set(ft)), dtype=np.int64)
    if len(stamps) == 0:
        raise CalibrationError(
            f"{bag}: no /joint_states and /base_ft samples with equal stamps "
            f"({len(joints)} joint states, {len(ft)} wrenches)")
    q, qd, tau = (np.array([joints[s][i] for s in stamps]) for i in range(3))
    return Inputs(stamps, q, qd, tau, np.array([ft[s] for s in stamps]))


def runs(stamps: np.ndarray, gap_s: float = DEFAULT_GAP_S) -> list[slice]:
    """Gap-free runs of samples (a step above gap_s starts a new one)."""
    breaks = np.flatnonzero(np.diff(stamps) > gap_s * 1e9) + 1
    edges = [0, *breaks.tolist(), len(stamps)]
    return [slice(a, b) for a, b in itertools.pairwise(edges) if b > a]


def residuals(inputs: Inputs, gain_joint: float, gain_base: float, dt: float,
              gap_s: float = DEFAULT_GAP_S, progress: bool = False) -> tuple[np.ndarray,
                                                                              list[slice]]:
    """The DOB's W_ext estimate (S, 13), restarted on every run, and the runs."""
    from cdm_ros.estimation.dob import DisturbanceObserver

    dob = DisturbanceObserver(gain_joint, gain_base, dt)
    out = np.zeros((len(inputs.stamps), 13))
    parts = runs(inputs.stamps, gap_s)
    for i, run in enumerate(parts):
        out[run] = dob.run(inputs.q[run], inputs.qd[run], inputs.tau[run],
                           inputs.wrench_mount[run])
        if progress:
            print(f"  DOB: run {i + 1}/{len(parts)} ({run.stop - run.start} samples)",
                  file=sys.stderr)
    return out, parts


def base_innovations(inputs: Inputs, w: np.ndarray) -> np.ndarray:
    """(S, 6) [N, N m] each sample's base F/T innovation given the DOB's estimates w
    (S, 13) (`DisturbanceObserver.innovation`: what dob_node publishes)."""
    from cdm_ros.estimation.dob import DisturbanceObserver

    dob = DisturbanceObserver()  # the innovation needs the model, not the gains
    return np.array([dob.innovation(inputs.q[i], inputs.qd[i], inputs.tau[i],
                                    inputs.wrench_mount[i], w[i]) for i in range(len(w))]
                    ).reshape(-1, 6)


def _dilate(mask: np.ndarray, margin: int) -> np.ndarray:
    """True within `margin` samples of any True (before and after)."""
    if margin <= 0 or not mask.any():
        return mask.copy()
    kernel = np.ones(2 * margin + 1)
    return np.convolve(mask.astype(float), kernel, mode="same") > 0


def free_mask(w: np.ndarray, parts: list[slice], force_threshold_n: float,
              torque_threshold_nm: float, margin: int) -> np.ndarray:
    """(S,) True where no contact is detected within `margin` samples and the observer
    started more than `margin` samples before (per sample: the detector's rule)."""
    force = np.linalg.norm(w[:, 7:10], axis=1)
    torque = np.max(np.abs(w[:, :7]), axis=1)
    contact = (force >= force_threshold_n) | (torque >= torque_threshold_nm)
    free = ~_dilate(contact, margin)
    for run in parts:
        free[run.start:min(run.start + margin, run.stop)] = False
    return free


def _stretches(mask: np.ndarray) -> list[slice]:
    """Consecutive True samples of mask."""
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [slice(a, b) for a, b in zip(starts, stops, strict=True)]


@dataclass(frozen=True)
class Calibration:
    joint_torque_sigma: np.ndarray
    """(7,) N m, each joint torque sensor."""
    base_force_sigma: float
    """N, each force axis."""
    base_torque_sigma: float
    """N m, each torque axis."""
    base_ft_bias: np.ndarray
    """(6,) [N, N m]: what the F/T sensor reads above the mount's true wrench."""
    samples_used: int
    samples: int

    def as_json(self) -> dict:
        return {"joint_torque_sigma": [float(v) for v in self.joint_torque_sigma],
                "base_force_sigma": float(self.base_force_sigma),
                "base_torque_sigma": float(self.base_torque_sigma),
                "base_ft_bias": [float(v) for v in self.base_ft_bias],
                "samples_used": self.samples_used, "samples": self.samples}


def estimate(w: np.ndarray, free: np.ndarray, gain_joint: float, gain_base: float,
             dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Sensor sigma (13,) and residual mean (13,) from the residual w (S, 13) on `free`
    (module docstring: std about each stretch's mean, divided by the filter's gain)."""
    from cdm_ros.runtime.contact_detection import observer_noise_gain

    stretches = [s for s in _stretches(free) if s.stop - s.start >= 2]
    n = sum(s.stop - s.start for s in stretches)
    if n < MIN_SAMPLES:
        raise CalibrationError(
            f"no contact-free stretch long enough: {n} usable samples (at least "
            f"{MIN_SAMPLES} needed); record the robot moving or at rest without contact")
    mean = sum(w[s].sum(axis=0) for s in stretches) / n
    ss = sum(((w[s] - w[s].mean(axis=0)) ** 2).sum(axis=0) for s in stretches)
    std = np.sqrt(ss / (n - len(stretches)))
    gains = np.repeat([observer_noise_gain(gain_joint, dt),
                       observer_noise_gain(gain_base, dt)], [7, 6])
    return std / gains, mean


def calibrate(inputs: Inputs, gain_joint: float = 100.0, gain_base: float = 100.0,
              dt: float = 1e-3, gap_s: float = DEFAULT_GAP_S, progress: bool = False
              ) -> Calibration:
    """The module docstring's two-pass estimate."""
    from cdm_ros.runtime.contact_detection import ContactDetector
    from cdm_ros.sensor_noise import DEFAULT_NOISE, SensorNoise

    w, parts = residuals(inputs, gain_joint, gain_base, dt, gap_s, progress)
    margin = math.ceil(MARGIN_TIME_CONSTANTS / (min(gain_joint, gain_base) * dt))
    noise, offset = DEFAULT_NOISE, np.zeros(13)
    for _ in range(2):
        det = ContactDetector.from_noise(noise, gain_joint, gain_base, dt)
        free = free_mask(w - offset, parts, det.force_threshold_n, det.torque_threshold_nm,
                         margin)
        sigma, mean = estimate(w, free, gain_joint, gain_base, dt)
        noise = SensorNoise(float(sigma[:7].max()), _rms(sigma[7:10]), _rms(sigma[10:]))
        offset = np.concatenate([np.zeros(7), mean[7:]])
    return Calibration(sigma[:7], _rms(sigma[7:10]), _rms(sigma[10:]), -mean[7:],
                       int(free.sum()), len(w))


def _rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(v))))


def parameter_yaml(cal: Calibration, bag: str) -> str:
    """The noise and bias parameters of cdm_node and dob_node, in config/cdm_ros.yaml's
    format."""
    per_joint = ", ".join(f"{v:.6g}" for v in cal.joint_torque_sigma)
    bias = ", ".join(f"{v:.6g}" for v in cal.base_ft_bias)
    return (
        f"# cdm calibrate {bag}: {cal.samples_used} of {cal.samples} samples without "
        "contact.\n"
        "# Give it after config/cdm_ros.yaml: --params-file config/cdm_ros.yaml "
        "--params-file <this file>.\n"
        "dob:\n"
        "  ros__parameters:\n"
        f"    base_ft_bias: [{bias}]\n"
        "cdm:\n"
        "  ros__parameters:\n"
        f"    joint_torque_noise_nm: {float(cal.joint_torque_sigma.max()):.6g}\n"
        f"    joint_torque_noise_per_joint_nm: [{per_joint}]\n"
        f"    base_force_noise_n: {cal.base_force_sigma:.6g}\n"
        f"    base_torque_noise_nm: {cal.base_torque_sigma:.6g}\n")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 folder with /joint_states and /base_ft")
    parser.add_argument("--json", help="write the estimate here (JSON)")
    parser.add_argument("--yaml", help="write cdm_node's noise parameters here")
    parser.add_argument("--gain-joint", type=float, default=100.0,
                        help="DOB gain K_J (1/s; dob_node's gain_joint, default 100)")
    parser.add_argument("--gain-base", type=float, default=100.0,
                        help="DOB gain K_B (1/s; dob_node's gain_base, default 100)")
    parser.add_argument("--sample-period", type=float, default=1e-3,
                        help="sensor period (s, default 0.001)")


def run(args: argparse.Namespace) -> int:
    from cdm_ros.bag.reader import BagError, truncation_reported

    for name in ("gain_joint", "gain_base", "sample_period"):
        value = getattr(args, name)
        if not (value > 0 and math.isfinite(value)):
            print(f"cdm calibrate: --{name.replace('_', '-')} must be > 0, got {value}",
                  file=sys.stderr)
            return 1
    try:
        with truncation_reported("cdm calibrate"):
            print(f"cdm calibrate: reading {args.bag}", file=sys.stderr)
            inputs = read_inputs(args.bag)
        print(f"cdm calibrate: {len(inputs.stamps)} joined samples; running the DOB",
              file=sys.stderr)
    except (BagError, CalibrationError) as err:
        print(f"cdm calibrate: {err}", file=sys.stderr)
        return 1
    try:
        cal = calibrate(inputs, args.gain_joint, args.gain_base, args.sample_period,
                        progress=True)
    except CalibrationError as err:
        print(f"cdm calibrate: {args.bag}: {err}", file=sys.stderr)
        return 1
    print(json.dumps(cal.as_json(), indent=2))
    try:
        if args.json:
            write_json_atomic(args.json, cal.as_json(), sort_keys=False)
        if args.yaml:
            Path(args.yaml).write_text(parameter_yaml(cal, args.bag))
    except OSError as err:
        print(f"cdm calibrate: cannot write: {err}", file=sys.stderr)
        return 1
    return 0
