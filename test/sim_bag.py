"""A short simulator recording written straight to a rosbag2 (no ROS graph): what
sim_driver_node would publish, from `cdm_ros.sim.stream.SimStream`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rclpy.serialization import serialize_message

from cdm_ros.bag.writer import BagWriter
from cdm_ros.constants import SIM_DT
from cdm_ros.nodes.messages import CloudBuilder, JointStateBuilder, WrenchBuilder
from cdm_ros.runtime import topics as T
from cdm_ros.runtime.pointcloud import pack_truth

T0_NS = 1_000_000_000


def write_sim_bag(path: Path, seed: int = 0, scenarios: int = 2, pause_s: float = 0.3,
                  truth: bool = True, made_up_estimates: bool = False) -> Path:
    """/joint_states, /base_ft (and /contact_truth) of `scenarios` simulated contacts
    with rests of pause_s between them, stamped from T0_NS at 1 kHz. made_up_estimates:
    also /contact_samples and /contact_markers every 16 ms in contact, made up (32
    samples per true contact, 1 cm off it along x; no CDM ran)."""
    from cdm_ros.nodes.cdm_node import markers_msg
    from cdm_ros.runtime.pointcloud import pack_xyz
    from cdm_ros.sim.stream import SimStream

    topics = [T.JOINT_STATES, T.BASE_FT] + ([T.CONTACT_TRUTH] if truth else [])
    if made_up_estimates:
        topics += [T.CONTACT_SAMPLES, T.CONTACT_MARKERS]
    w = BagWriter(path, topics)
    joints, ft, cloud = JointStateBuilder(), WrenchBuilder(), CloudBuilder()
    k = 0
    for seg in SimStream(seed=seed, scenarios=scenarios, pause_s=pause_s).segments():
        for i in range(len(seg)):
            stamp = T0_NS + round(k * SIM_DT * 1e9)
            w.write(T.JOINT_STATES.name, stamp, serialize_message(
                joints.build(stamp, seg.q[i], seg.qd[i], seg.tau_joint[i])))
            w.write(T.BASE_FT.name, stamp, serialize_message(
                ft.build(stamp, seg.wrench_mount[i])))
            if truth:
                w.write(T.CONTACT_TRUTH.name, stamp, serialize_message(
                    cloud.build(stamp, pack_truth(*seg.truth(i)))))
            points = seg.truth(i)[0]
            if made_up_estimates and len(points) and k % 16 == 0:
                centres = points + np.array([0.01, 0.0, 0.0])
                w.write(T.CONTACT_SAMPLES.name, stamp, serialize_message(
                    cloud.build(stamp, pack_xyz(np.repeat(centres, 32, axis=0)))))
                w.write(T.CONTACT_MARKERS.name, stamp, serialize_message(
                    markers_msg(stamp, centres)))
            k += 1
    w.close()
    return path
