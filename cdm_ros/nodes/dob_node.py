"""Disturbance observer: /joint_states + /base_ft -> /external_joint_torque,
/external_base_wrench (and /base_wrench_innovation).

Thin adapter over `cdm_ros.runtime.observer.ObserverRuntime` (pairing by stamp, gap rule)
and `cdm_ros.estimation.dob.DisturbanceObserver`:
- /joint_states and /base_ft samples are validated (joint names, lengths, NaN/Inf,
  frame, stamp order) and joined by stamp (exact; `pair_tolerance_s` for drivers that
  stamp the sensors separately);
- each joined sample updates the observer and publishes, with the joint states' stamp,
  /external_joint_torque (sensor_msgs/JointState: joint_1..7, effort = tau_ext N m) and
  /external_base_wrench (geometry_msgs/WrenchStamped, base_link: F_ext N, T_ext N m
  about the base origin) and, with `publish_innovation` (default), the sample's base
  F/T innovation /base_wrench_innovation (WrenchStamped, base_link: the F/T reading less
  the model's prediction of it from the estimate, `cdm_ros.estimation.innovation`);
- a step between joined stamps above `gap_threshold_s` (default 5 ms) restarts the
  observer (its integral would be wrong across lost samples), as does a source restart.
A rejected message is dropped with a throttled warning and counted in /diagnostics.

Parameters: the `PARAMS` table below (types, ranges, defaults, descriptions), plus
count_file and input_reliability (`common.COMMON`); `--help` prints them, and
config/cdm_ros.yaml and msg_conventions.md document them.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState

from cdm_ros.nodes.common import BaseNode, StartupError, input_batch_param, run_node
from cdm_ros.nodes.messages import RawReader
from cdm_ros.nodes.params import Param, check_unique
from cdm_ros.runtime import topics as T
from cdm_ros.runtime.cdr import JointStateEncoder, WrenchEncoder
from cdm_ros.runtime.stats import ReasonCounter
from cdm_ros.runtime.validation import (
    InputRejected,
    JointStateReader,
    StreamClocks,
    header_stamp_ns,
    read_wrench,
)
from cdm_ros.runtime.window import DEFAULT_PERIOD_TOLERANCE

if TYPE_CHECKING:
    from cdm_ros.runtime.observer import ObserverOutput

NODE_NAME = T.DOB_NODE


DEFAULT_GAIN_JOINT = DEFAULT_GAIN_BASE = 100.0
"""= cdm_ros.estimation.dob's defaults (1/s; a test holds them equal): not imported
from there, which would load Pinocchio for `--help`."""

PARAMS = check_unique((
    input_batch_param(0.002),
    Param("gain_joint", DEFAULT_GAIN_JOINT, "Momentum observer gain K_J.", "1/s",
          0.001, 10000.0),
    Param("gain_base", DEFAULT_GAIN_BASE, "Base wrench observer gain K_B.", "1/s",
          0.001, 10000.0),
    Param("sample_period_s", 0.001, "Sensor period (the observers' time step).", "s",
          1e-5, 1.0),
    Param("sample_period_tolerance", DEFAULT_PERIOD_TOLERANCE, "Accepted deviation of a "
          "step between joined samples from sample_period_s, as a fraction of it: a "
          "shorter step is dropped (spacing_short), a longer one counted (spacing_long).",
          "", 0.0, 0.49),
    Param("pair_tolerance_s", 0.0, "Largest stamp difference between /joint_states and "
          "/base_ft joined into one sample (below sample_period_s / 2).", "s", 0.0, 0.5),
    Param("gap_threshold_s", 0.005, "A larger step between samples restarts the "
          "observer.", "s", 1e-5, 10.0),
    Param("ft_frame_id", T.BASE_FRAME, "Required frame_id of /base_ft."),
    Param("base_ft_bias", (0.0,) * 6, "Bias of the base F/T reading [Fx, Fy, Fz, Tx, Ty, "
          "Tz], subtracted from every /base_ft sample before the observer (`cdm "
          "calibrate` estimates it from a recording at rest).", "N, N m", -1000.0, 1000.0),
    Param("publish_innovation", True, "Publish /base_wrench_innovation: each sample's F/T "
          "reading less the model's prediction of it from the estimate (cdm_node counts "
          "a contact that began at the newest sample from it)."),
))
"""dob_node's parameters (plus `common.COMMON`)."""


class DobNode(BaseNode):
    PARAMS = PARAMS

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        from cdm_ros.estimation.dob import DisturbanceObserver
        from cdm_ros.runtime.observer import ObserverRuntime

        gain_joint, gain_base = self.param("gain_joint"), self.param("gain_base")
        dt = self.param("sample_period_s")
        tolerance = self.param("pair_tolerance_s")
        gap = self.param("gap_threshold_s")
        self.ft_frame = self.param("ft_frame_id")
        self.ft_bias = np.asarray(self.param("base_ft_bias"), dtype=float)
        if self.ft_bias.shape != (6,):
            raise StartupError(f"base_ft_bias needs 6 values [N, N m], got {list(self.ft_bias)}")
        if not (gain_joint * dt < 1 and gain_base * dt < 1):
            raise StartupError("need gain_joint * sample_period_s < 1 and gain_base * "
                               f"sample_period_s < 1, got {gain_joint * dt:g}, "
                               f"{gain_base * dt:g}")
        if not 0 <= tolerance < dt / 2:
            raise StartupError("pair_tolerance_s must be in [0, sample_period_s / 2)")
        innovation = self.param("publish_innovation")
        self.runtime = ObserverRuntime(DisturbanceObserver(gain_joint, gain_base, dt),
                                       round(tolerance * 1e9), gap, dt,
                                       self.param("sample_period_tolerance"),
                                       innovation)
        self.rejected = ReasonCounter()
        self.joints = JointStateReader()
        self.clocks = StreamClocks(("joint_states", "base_ft"))
        # 1 kHz in and out as CDR bytes (runtime.cdr): no rclpy message objects
        self.read_joints, self.read_ft = RawReader(JointState), RawReader(WrenchStamped)
        self.out_tau = JointStateEncoder(T.JOINT_NAMES)
        self.out_wrench = WrenchEncoder(T.BASE_FRAME)
        self.pub_tau = self.publisher(JointState, T.EXTERNAL_JOINT_TORQUE)
        self.pub_wrench = self.publisher(WrenchStamped, T.EXTERNAL_BASE_WRENCH)
        self.pub_innovation = (self.publisher(WrenchStamped, T.BASE_WRENCH_INNOVATION)
                               if innovation else None)
        self.subscribe(JointState, T.JOINT_STATES, self.on_joint_state, raw=True)
        self.subscribe(WrenchStamped, T.BASE_FT, self.on_ft, raw=True)
        self._gaps_logged = 0
        self.consumers: list[Callable[[ObserverOutput], None]] = []
        """Called with every published estimate, in the executor's thread: a node in
        the same process that takes it without DDS (`composed_node`)."""

    def _reject(self, topic: str, err: InputRejected) -> None:
        self.rejected[err.reason] += 1
        self.warn_throttled(f"{topic} {err.reason}", f"{topic}: dropped ({err.reason}): {err}")

    def _stamp(self, stream: str, msg) -> int:
        stamp = header_stamp_ns(msg)
        if self.clocks.check(stream, stamp):
            self.get_logger().warning(f"/{stream}: stamps jumped back: source restarted")
            self.runtime.restart()
        return stamp

    def on_joint_state(self, data: bytes) -> None:
        try:  # content first: a rejected message leaves the stream's state alone
            msg = self.read_joints(data)
            q, qd, tau = self.joints.read(msg)
            stamp = self._stamp("joint_states", msg)
            outputs = self.runtime.add_joint_state(stamp, q, qd, tau)
        except InputRejected as err:
            self._reject("/joint_states", err)
            return
        self._publish(outputs)

    def on_ft(self, data: bytes) -> None:
        try:
            msg = self.read_ft(data)
            wrench = read_wrench(msg, self.ft_frame) - self.ft_bias
            stamp = self._stamp("base_ft", msg)
            outputs = self.runtime.add_ft(stamp, wrench)
        except InputRejected as err:
            self._reject("/base_ft", err)
            return
        self._publish(outputs)

    def _publish(self, outputs) -> None:
        for out in outputs:
            if self.runtime.gaps > self._gaps_logged:
                self._gaps_logged = self.runtime.gaps
                self.warn_throttled("gap", f"gap of {self.runtime.last_gap_ns * 1e-6:.1f} ms "
                                    "in the input stream: observer restarted")
            self.pub_tau.publish(self.out_tau.encode(out.stamp_ns, effort=out.wrench[:7]))
            self.pub_wrench.publish(self.out_wrench.encode(out.stamp_ns, out.wrench[7:13]))
            if self.pub_innovation is not None:
                self.pub_innovation.publish(self.out_wrench.encode(out.stamp_ns,
                                                                   out.innovation))
            for consume in self.consumers:
                consume(out)

    def diagnostic_values(self):
        values = {"observer_restarts": self.runtime.resets, "stream_gaps": self.runtime.gaps,
                  "unpaired_inputs": self.runtime.joiner.unpaired,
                  "spacing_short": self.runtime.off_period["spacing_short"],
                  "spacing_long": self.runtime.off_period["spacing_long"]}
        return self.with_rejections(values, self.rejected)


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(DobNode, NODE_NAME, args))


if __name__ == "__main__":
    main()
