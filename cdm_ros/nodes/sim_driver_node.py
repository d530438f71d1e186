"""Simulated Gen3 driver: replays MuJoCo contact scenarios as /joint_states, /base_ft.

Each scenario (and the rest between scenarios) is rolled out in MuJoCo ahead of time
(`cdm_ros.sim.stream`), then published sample by sample at 1 kHz times
`real_time_factor` (wall clock). Per sample, with one stamp for all three topics:
- /joint_states (sensor_msgs/JointState): joint_1..7, position rad, velocity rad/s,
  effort = measured link-side joint torque N m;
- /base_ft (geometry_msgs/WrenchStamped, base_link): the F/T reading, the wrench the
  mount exerts on base_link at its origin [N, N m];
- /contact_truth (sensor_msgs/PointCloud2, base_link): one point per active contact,
  fields x y z (m) fx fy fz (N, force on the robot) link (int32); empty at rest.
Stamps are the simulated sample times on the node's clock: t_k = t_0 + k * 1 ms, t_0 the
node clock when publishing starts. They advance exactly 1 ms per sample whatever the
real-time factor or scheduling jitter (a late sample is published late, never
re-stamped), so with real_time_factor 1 they follow the wall clock, and below 1 they
fall behind it.

Parameters: the `PARAMS` table below (types, ranges, defaults, descriptions), plus
count_file and input_reliability (`common.COMMON`); `--help` prints them, and
config/cdm_ros.yaml and msg_conventions.md document them.
With `scenarios` > 0 the node exits (status 0) after the last rest.
"""

from __future__ import annotations

import sys
import threading
import time

import rclpy
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState, PointCloud2

from cdm_ros.constants import SIM_DT
from cdm_ros.nodes.common import BaseNode, StartupError, run_node
from cdm_ros.nodes.params import INT32_MAX, Param, check_unique
from cdm_ros.runtime import topics as T
from cdm_ros.runtime.cdr import CloudEncoder, JointStateEncoder, WrenchEncoder
from cdm_ros.runtime.pointcloud import pack_truth

NODE_NAME = T.SIM_DRIVER_NODE
MAX_LAG_S = 0.5
"""Behind schedule by more than this (s, wall), the schedule is re-anchored instead of
publishing the backlog in one burst (no sample is skipped; the stamps stay 1 ms apart)."""


PARAMS = check_unique((
    Param("seed", 0, "Seed of the scenarios and the sensor noise.", low=0, high=INT32_MAX),
    Param("scenarios", 0, "Scenarios to play (0: forever; N: exit after the last rest).",
          low=0, high=INT32_MAX),
    Param("real_time_factor", 1.0, "Publishing rate / 1 kHz (wall clock).", "", 0.001,
          1000.0),
    Param("pause_s", 0.2, "Rest between scenarios (simulated time).", "s", 0.0, 3600.0),
    Param("sensor_noise", True, "Add the sensors' noise (cdm_ros.sensor_noise's defaults)."),
    Param("wait_for_subscribers", 0, "Before publishing, wait until /joint_states has "
          "this many subscribers and the other topics one (0: start at once).", low=0,
          high=1000),
    Param("wait_timeout_s", 60.0, "Longest wait for subscribers (then publishing "
          "anyway).", "s", 0.0, 86400.0),
))
"""sim_driver_node's parameters (plus `common.COMMON`)."""


class SimDriverNode(BaseNode):
    PARAMS = PARAMS

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        from cdm_ros.sim.sensors import DEFAULT_NOISE, NOISE_FREE
        from cdm_ros.sim.stream import SimStream

        self.seed, self.scenarios = self.param("seed"), self.param("scenarios")
        self.rtf, self.pause_s = self.param("real_time_factor"), self.param("pause_s")
        noise = self.param("sensor_noise")
        self.wait_for = self.param("wait_for_subscribers")
        self.wait_timeout_s = self.param("wait_timeout_s")
        try:
            self.stream = SimStream(self.seed, self.scenarios, self.pause_s,
                                    DEFAULT_NOISE if noise else NOISE_FREE)
        except ValueError as err:
            raise StartupError(str(err)) from err
        self.pub_joints = self.publisher(JointState, T.JOINT_STATES)
        self.pub_ft = self.publisher(WrenchStamped, T.BASE_FT)
        self.pub_truth = self.publisher(PointCloud2, T.CONTACT_TRUTH)
        # 1 kHz as CDR bytes (runtime.cdr): no rclpy message objects
        self.joints = JointStateEncoder(T.JOINT_NAMES)
        self.ft, self.truth = WrenchEncoder(T.BASE_FRAME), CloudEncoder(T.BASE_FRAME)
        self.samples = 0
        self.scenario = -1
        self.reanchored = 0
        self.done = False

    # -- publishing
    def _publish_sample(self, seg, k: int, stamp_ns: int) -> None:
        self.pub_joints.publish(self.joints.encode(stamp_ns, seg.q[k], seg.qd[k],
                                                   seg.tau_joint[k]))
        self.pub_ft.publish(self.ft.encode(stamp_ns, seg.wrench_mount[k]))
        points, forces, links = seg.truth(k)
        self.pub_truth.publish(self.truth.encode(stamp_ns, pack_truth(points, forces, links)))

    def _wait_for_subscribers(self, executor, stop: threading.Event) -> bool:
        if self.wait_for <= 0:
            return True
        deadline = time.monotonic() + self.wait_timeout_s
        while not stop.is_set() and time.monotonic() < deadline:
            if (self.pub_joints.publisher.get_subscription_count() >= self.wait_for
                    and self.pub_ft.subscribed() and self.pub_truth.subscribed()):
                return True
            executor.spin_once(timeout_sec=0.05)
        if not stop.is_set():
            self.get_logger().error(
                f"fewer than {self.wait_for} subscribers on /joint_states after "
                f"{self.wait_timeout_s:g} s; publishing anyway")
        return not stop.is_set()

    def spin(self, executor, stop: threading.Event) -> None:
        if not self._wait_for_subscribers(executor, stop):
            return
        period_wall = SIM_DT / self.rtf
        dt_ns = round(SIM_DT * 1e9)
        t0_ns = self.now_ns()
        start = time.monotonic()
        k_total = 0
        self.get_logger().info(
            f"publishing seed={self.seed} scenarios={self.scenarios or 'forever'} "
            f"real_time_factor={self.rtf:g}")
        next_spin = start
        for seg in self.stream.segments():
            if seg.kind == "scenario":
                self.scenario = seg.scenario
            for k in range(len(seg)):
                if stop.is_set() or not rclpy.ok(context=self.context):
                    return
                due = start + k_total * period_wall
                now = time.monotonic()
                if now - due > MAX_LAG_S:
                    self.reanchored += 1
                    self.get_logger().warning(
                        f"{now - due:.2f} s behind schedule (overloaded?): re-anchoring",
                        throttle_duration_sec=5.0)
                    start += now - due
                elif due > now:
                    time.sleep(due - now)
                self._publish_sample(seg, k, t0_ns + k_total * dt_ns)
                k_total += 1
                self.samples = k_total
                if time.monotonic() >= next_spin:  # parameters, diagnostics
                    executor.spin_once(timeout_sec=0.0)
                    next_spin = time.monotonic() + 0.01
        self.done = True
        self.get_logger().info(f"all {self.scenarios} scenarios published ({k_total} samples)")

    def diagnostic_values(self):
        values = {"samples": self.samples, "scenario": self.scenario,
                  "real_time_factor": self.rtf, "reanchored": self.reanchored}
        return 0, "running" if not self.done else "done", values


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(SimDriverNode, NODE_NAME, args))


if __name__ == "__main__":
    main()
