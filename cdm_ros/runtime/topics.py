"""The pipeline's ROS interface, defined once: topic names, types, frames, QoS depths.

Used by the nodes, the launch file's parameters, the bag recorder and `cdm score`; the
user-facing description of every topic is msg_conventions.md. Types are rosidl names
("pkg/msg/Type"), as rosbag2 writes them.
"""

from __future__ import annotations

from dataclasses import dataclass

from cdm_ros.constants import N_JOINTS

BASE_FRAME = "base_link"
"""Frame of every wrench and contact point the pipeline publishes (REP 103/105)."""

JOINT_NAMES: tuple[str, ...] = tuple(f"joint_{i}" for i in range(1, N_JOINTS + 1))
"""Joint names in /joint_states and /external_joint_torque, base to wrist."""

SENSOR_DEPTH = 1000
"""KEEP_LAST depth of the 1 kHz topics (1 s): a subscriber may fall that far behind
before a RELIABLE writer overwrites what it has not acknowledged."""
OUTPUT_DEPTH = 100
"""KEEP_LAST depth of the 62.5 Hz outputs and /diagnostics (1.6 s at 62.5 Hz)."""
RECORDER_DEPTH = 5000
"""KEEP_LAST depth of the recorder's subscriptions (5 s at 1 kHz)."""


@dataclass(frozen=True)
class Topic:
    name: str
    msgtype: str
    depth: int
    rate_hz: float
    """Nominal rate (real time; 0 for event-driven)."""


JOINT_STATES = Topic("/joint_states", "sensor_msgs/msg/JointState", SENSOR_DEPTH, 1000.0)
BASE_FT = Topic("/base_ft", "geometry_msgs/msg/WrenchStamped", SENSOR_DEPTH, 1000.0)
CONTACT_TRUTH = Topic("/contact_truth", "sensor_msgs/msg/PointCloud2", SENSOR_DEPTH, 1000.0)
EXTERNAL_JOINT_TORQUE = Topic("/external_joint_torque", "sensor_msgs/msg/JointState",
                              SENSOR_DEPTH, 1000.0)
EXTERNAL_BASE_WRENCH = Topic("/external_base_wrench", "geometry_msgs/msg/WrenchStamped",
                             SENSOR_DEPTH, 1000.0)
BASE_WRENCH_INNOVATION = Topic("/base_wrench_innovation", "geometry_msgs/msg/WrenchStamped",
                               SENSOR_DEPTH, 1000.0)
"""The base F/T reading less the DOB's prediction of it (base_link, N and N m): a
contact begun at this sample, which the DOB's estimate does not show yet."""
CONTACT_SAMPLES = Topic("/contact_samples", "sensor_msgs/msg/PointCloud2", OUTPUT_DEPTH, 62.5)
CONTACT_MARKERS = Topic("/contact_markers", "visualization_msgs/msg/MarkerArray",
                        OUTPUT_DEPTH, 62.5)
CONTACT_STATE = Topic("/contact_state", "std_msgs/msg/Int8", OUTPUT_DEPTH, 62.5)
CONTACT_INPUT_JOINTS = Topic("/contact_inputs/joint_state", "sensor_msgs/msg/JointState",
                             OUTPUT_DEPTH, 62.5)
"""What cdm_node estimated each /contact_samples cloud from, stamped like it: q (position,
rad) and tau_ext (effort, N m) at the window's last sample. With /contact_inputs/base_wrench
a scorer needs no 1 kHz subscription (qp_checker_node inputs:=cdm)."""
CONTACT_INPUT_WRENCH = Topic("/contact_inputs/base_wrench", "geometry_msgs/msg/WrenchStamped",
                             OUTPUT_DEPTH, 62.5)
"""The base wrench F_ext (base_link, N and N m) each cloud was estimated from."""
CONTACT_SCORE = Topic("/contact_score", "diagnostic_msgs/msg/DiagnosticArray",
                      OUTPUT_DEPTH, 62.5)
DIAGNOSTICS = Topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", OUTPUT_DEPTH, 1.0)

ALL_TOPICS: tuple[Topic, ...] = (
    JOINT_STATES, BASE_FT, CONTACT_TRUTH, EXTERNAL_JOINT_TORQUE, EXTERNAL_BASE_WRENCH,
    BASE_WRENCH_INNOVATION, CONTACT_SAMPLES, CONTACT_MARKERS, CONTACT_STATE,
    CONTACT_INPUT_JOINTS, CONTACT_INPUT_WRENCH, CONTACT_SCORE, DIAGNOSTICS)
"""Every topic of the system (what the recorder records by default)."""

TOPICS_BY_NAME: dict[str, Topic] = {t.name: t for t in ALL_TOPICS}

CDM_INPUTS: tuple[Topic, ...] = (JOINT_STATES, EXTERNAL_JOINT_TORQUE, EXTERNAL_BASE_WRENCH)
"""cdm_node's 1 kHz inputs (watched for stalls; not subscribed to when it runs linked to
the DOB in one process, `nodes.composed_node`)."""
CDM_OPTIONAL_INPUTS: tuple[Topic, ...] = (BASE_WRENCH_INNOVATION,)
"""cdm_node's optional 1 kHz input (`use_base_innovation`; not watched, not subscribed to
when linked)."""

# /contact_state codes (std_msgs/Int8).
STATE_NONE, STATE_SINGLE_CONTACT, STATE_DUAL_CONTACT = 0, 1, 2
"""/contact_state: 0 no contact detected, 1 one contact, 2 two contacts (classifier); 1
also while a contact that began inside the window awaits its first estimate."""

# Node names (as in launch/cdm.launch.py); each node's /diagnostics status has its name.
SIM_DRIVER_NODE, DOB_NODE, CDM_NODE, QP_CHECKER_NODE = "sim_driver", "dob", "cdm", "qp_checker"
RECORDER_NODE = "cdm_recorder"
