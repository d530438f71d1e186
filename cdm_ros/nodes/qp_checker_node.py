"""QP checker: scores every /contact_samples cloud against the DOB estimate at its stamp.

Thin adapter over `cdm_ros.runtime.qp_runtime.QPRuntime`, which calls the QP library
(`cdm_ros.qp.scoring.score_samples`: eq. (2) with the friction cone, k-means clusters and
best of samples):
- /joint_states (q), /external_joint_torque and /external_base_wrench are validated,
  joined by stamp and kept for `buffer_s` (2 s); with `inputs:=cdm` the q, tau_ext and
  base wrench cdm_node estimated each cloud from (/contact_inputs/joint_state and
  /contact_inputs/base_wrench, stamped like the cloud) instead: the same scores of
  cdm_node's clouds without three 1 kHz subscriptions;
- each /contact_samples cloud is joined by stamp with its /contact_markers (the number
  of SPHERE markers is cdm_node's n_c) and scored with q and W_ext_hat at that stamp;
- /contact_score (diagnostic_msgs/DiagnosticArray, stamped like the cloud): statuses
  "clusters", "best_of_samples" and "samples" with the QP errors, the contact points and
  the QP's contact forces (layout: `cdm_ros.runtime.qp_runtime.report`,
  msg_conventions.md);
- /diagnostics (1 Hz): scored clouds, dropped ones by reason, QP time p50/p99.
A message that cannot be used (a cloud with an unknown field datatype, without x/y/z, in
another frame than base_link, NaN/Inf, ...) is dropped with a throttled warning and
counted (`rejected.<reason>`); the node keeps running and scores the next good cloud.

It scores with the paper's unweighted QP (W = identity in eq. (2)), so its figures
compare with the paper's and do not depend on a noise model: it has no noise parameters
(cdm_node's refinement is what weights by the sensor noise).

Parameters: the `PARAMS` table below (types, ranges, defaults, descriptions), plus
count_file and input_reliability (`common.COMMON`); `--help` prints them, and
config/cdm_ros.yaml and msg_conventions.md document them.
"""

from __future__ import annotations

import sys

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState, PointCloud2
from visualization_msgs.msg import Marker, MarkerArray

from cdm_ros.nodes.common import BaseNode, input_batch_param, run_node
from cdm_ros.nodes.messages import diagnostic_array, diagnostic_status
from cdm_ros.nodes.params import INT32_MAX, Param, check_unique
from cdm_ros.runtime import topics as T
from cdm_ros.runtime.pointcloud import unpack_xyz
from cdm_ros.runtime.stats import ReasonCounter
from cdm_ros.runtime.validation import (
    InputRejected,
    JointStateReader,
    StreamClocks,
    header_stamp_ns,
    read_wrench,
    require_frame,
)

NODE_NAME = T.QP_CHECKER_NODE


PARAMS = check_unique((
    input_batch_param(0.005),
    Param("buffer_s", 2.0, "History of q and W_ext_hat kept for the clouds to be "
          "scored at their stamps.", "s", 0.01, 600.0),
    Param("max_backlog", 32, "Clouds waiting to be scored at most (when scoring falls "
          "behind, the oldest are dropped, counted).", low=1, high=100000),
    Param("top_m", 8, "Samples per cluster in the dual best-of-samples pair search.",
          low=1, high=1024),
    Param("seed", 0, "k-means seed.", low=0, high=INT32_MAX),
    Param("pair_tolerance_s", 0.0, "Largest stamp difference of the inputs joined into "
          "one sample.", "s", 0.0, 0.5),
    Param("inputs", "cdm", "Where q and W_ext_hat come from: 'cdm' (what cdm_node "
          "estimated each cloud from, /contact_inputs/*, 62.5 Hz) or 'streams' (the 1 kHz "
          "/joint_states, /external_joint_torque, /external_base_wrench: scores any "
          "estimator's clouds).", choices=("cdm", "streams")),
))
"""qp_checker_node's parameters (plus `common.COMMON`)."""


class QPCheckerNode(BaseNode):
    PARAMS = PARAMS

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        from cdm_ros.runtime.qp_runtime import TAU, WRENCH, Q, QPRuntime

        self.Q, self.TAU, self.WRENCH = Q, TAU, WRENCH
        buffer_s, backlog = self.param("buffer_s"), self.param("max_backlog")
        top_m, seed = self.param("top_m"), self.param("seed")
        tolerance = self.param("pair_tolerance_s")
        self.runtime = QPRuntime(buffer_s=buffer_s, tolerance_ns=round(tolerance * 1e9),
                                 top_m=top_m, seed=seed, max_pending=backlog)
        self.runtime.warm_up()
        self.rejected = ReasonCounter()
        self.joints = JointStateReader()
        self.clocks = StreamClocks(("q", "tau", "wrench", "samples", "markers"))
        self.pub_score = self.publisher(DiagnosticArray, T.CONTACT_SCORE)
        streams = self.param("inputs") == "streams"
        self.wrench_topic = (T.EXTERNAL_BASE_WRENCH if streams else T.CONTACT_INPUT_WRENCH).name
        if streams:
            self.subscribe(JointState, T.JOINT_STATES, self.on_joint_state)
            self.subscribe(JointState, T.EXTERNAL_JOINT_TORQUE, self.on_tau_ext)
            self.subscribe(WrenchStamped, T.EXTERNAL_BASE_WRENCH, self.on_base_wrench)
        else:
            self.subscribe(JointState, T.CONTACT_INPUT_JOINTS, self.on_cdm_joints)
            self.subscribe(WrenchStamped, T.CONTACT_INPUT_WRENCH, self.on_base_wrench)
        self.subscribe(PointCloud2, T.CONTACT_SAMPLES, self.on_samples)
        self.subscribe(MarkerArray, T.CONTACT_MARKERS, self.on_markers)

    def _checked(self, topic: str, clock: str, msg, read, add) -> None:
        """read(msg) -> value (validates), then the stamp order, then add(stamp, value)."""
        try:
            value = read(msg)
            stamp = header_stamp_ns(msg)
            if self.clocks.check(clock, stamp):
                self.get_logger().warning(f"{topic}: stamps jumped back: source restarted")
                self.runtime.restart()
            add(stamp, value)
        except (InputRejected, ValueError) as err:
            reason = getattr(err, "reason", "malformed")
            self.rejected[reason] += 1
            self.warn_throttled(f"{topic} {reason}", f"{topic}: dropped ({reason}): {err}")
            return
        self._score_ready()

    def on_joint_state(self, msg: JointState) -> None:
        self._checked(T.JOINT_STATES.name, "q", msg,
                      lambda m: self.joints.read(m, ("position",))[0],
                      lambda s, v: self.runtime.add_input(self.Q, s, v))

    def on_tau_ext(self, msg: JointState) -> None:
        self._checked(T.EXTERNAL_JOINT_TORQUE.name, "tau", msg,
                      lambda m: self.joints.read(m, ("effort",))[0],
                      lambda s, v: self.runtime.add_input(self.TAU, s, v))

    def on_cdm_joints(self, msg: JointState) -> None:
        def add(stamp: int, value) -> None:
            self.runtime.add_input(self.Q, stamp, value[0])
            self.runtime.add_input(self.TAU, stamp, value[1])

        self._checked(T.CONTACT_INPUT_JOINTS.name, "q", msg,
                      lambda m: self.joints.read(m, ("position", "effort")), add)

    def on_base_wrench(self, msg: WrenchStamped) -> None:
        self._checked(self.wrench_topic, "wrench", msg, read_wrench,
                      lambda s, v: self.runtime.add_input(self.WRENCH, s, v))

    def on_samples(self, msg: PointCloud2) -> None:
        def read(m: PointCloud2):
            # The QP is solved in base_link: points in another frame would be scored as
            # if they were in it (no transforms here), so such a cloud is rejected.
            require_frame(m, T.BASE_FRAME, "cloud")
            points = unpack_xyz(m)  # InputRejected for a cloud it cannot read
            if len(points) == 0 or not (abs(points) < 1e3).all():
                raise InputRejected("non_finite", "empty cloud, or NaN/Inf/absurd points")
            return points

        self._checked(T.CONTACT_SAMPLES.name, "samples", msg, read, self.runtime.add_samples)

    def on_markers(self, msg: MarkerArray) -> None:
        if not msg.markers:
            return
        spheres = sum(1 for m in msg.markers
                      if m.type == Marker.SPHERE and m.action == Marker.ADD)
        self._checked(T.CONTACT_MARKERS.name, "markers", msg.markers[0], lambda m: spheres,
                      self.runtime.add_markers)

    def _score_ready(self) -> None:
        from cdm_ros.runtime.qp_runtime import report

        for req in self.runtime.ready_requests():
            try:
                scored = self.runtime.score(req)
            except Exception as err:  # a failed solve must not stop the node
                self.runtime.stats.dropped["qp_error"] += 1
                self.warn_throttled("qp_error", f"QP failed: {err!r}")
                continue
            statuses = [diagnostic_status(name, values, 0, "", "kinova_gen3")
                        for name, values in report(scored)]
            self.pub_score.publish(diagnostic_array(req.stamp_ns, statuses, T.BASE_FRAME))

    def diagnostic_values(self):
        st = self.runtime.stats
        values = {"scored": st.scored, "dropped_clouds": st.dropped.total_count(),
                  **{f"dropped.{k}": v for k, v in sorted(st.dropped.items())},
                  "pending_clouds": len(self.runtime.pending),
                  **{f"qp_time.{k}": v for k, v in st.solve.summary().items()}}
        return self.with_rejections(values, self.rejected)


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(QPCheckerNode, NODE_NAME, args))


if __name__ == "__main__":
    main()
