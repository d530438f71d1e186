"""Keep ROS 2 (DDS) traffic of tests, demos and CI on this machine.

ROS 2 nodes discover each other by multicast on every network interface by default,
so two test runs, a CI job and a developer's demo on the same LAN (or the same host)
would see each other's topics and cross-talk. :func:`configure_local_dds` pins the
process to loopback discovery (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, the Jazzy
replacement for ``ROS_LOCALHOST_ONLY``), optionally to its own DDS domain, and to the
Fast DDS RMW that ships as a pip wheel (``ros-rmw-fastrtps-cpp``).

The RMW reads these variables when a context is initialised, so call this *before*
``rclpy.init()``; it is safest before ``import rclpy``. This module deliberately does
not import rclpy, so importing it is cheap and never fixes the RMW configuration early.
Values the user already exported are respected, except ``ROS_DOMAIN_ID`` when the
caller passes one explicitly.
"""

from __future__ import annotations

import os

__all__ = ["configure_local_dds"]

DEFAULT_RMW = "rmw_fastrtps_cpp"


def configure_local_dds(domain_id: int | None = None) -> None:
    """Set the DDS environment for local-only ROS 2 communication.

    Args:
        domain_id: ROS domain (0..232 is the portable range) to force via
            ``ROS_DOMAIN_ID``. ``None`` leaves any existing ``ROS_DOMAIN_ID`` alone
            (and sets none, i.e. the RMW default 0).
    """
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("RMW_IMPLEMENTATION", DEFAULT_RMW)
    if domain_id is not None:
        domain_id = int(domain_id)
        if not 0 <= domain_id <= 232:
            raise ValueError(f"ROS_DOMAIN_ID must be in 0..232, got {domain_id}")
        os.environ["ROS_DOMAIN_ID"] = str(domain_id)
