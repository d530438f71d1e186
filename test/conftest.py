"""Test-session setup shared by every test module.

DDS must stay on this machine and apart from any other ROS 2 process: before anything
imports rclpy (this file is loaded before test modules are collected), pin discovery to
localhost and give this pytest session its own ROS_DOMAIN_ID, chosen from the process
id so parallel runs (two CI jobs, a developer's demo) don't cross-talk. Tests always
use their own domain, whatever the environment says.

The domain is 1..100: on Linux, Fast DDS ports for domains above 101 fall into the
kernel's ephemeral port range (ROS 2 docs, "The ROS_DOMAIN_ID"), and 0 is everyone's
default.
"""

from __future__ import annotations

import os

from cdm_ros.ros_env import configure_local_dds

TEST_DOMAIN_ID = 1 + os.getpid() % 100
configure_local_dds(domain_id=TEST_DOMAIN_ID)
