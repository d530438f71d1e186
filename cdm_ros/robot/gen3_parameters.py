"""The published Kinova Gen3 7-DOF parameters: the one source of the robot description.

Transcribed from `shared/robot/gen3_parameters.md`. Only `generate.py` reads this table;
everything else loads the generated URDF (`description/gen3.urdf`), so the kinematics and
inertias exist in exactly one place. Units: m, kg, kg*m^2, rad; quaternions (w, x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LinkParams:
    """One body of the chain and the joint that connects it to its parent."""

    name: str
    parent: str
    pos: tuple[float, float, float]
    """Origin of this body's frame in the parent frame (m)."""
    quat: tuple[float, float, float, float]
    """Orientation of this body's frame in the parent frame (w, x, y, z)."""
    joint: str | None
    """Joint name (rotation about this frame's z axis), None for a fixed attachment."""
    limit: float | None
    """Symmetric position limit (rad); None for joints without a mechanical stop."""
    mass: float
    com: tuple[float, float, float]
    inertia_quat: tuple[float, float, float, float]
    """Principal axes of inertia in the body frame (w, x, y, z)."""
    inertia_diag: tuple[float, float, float]
    """Principal moments of inertia (kg m^2)."""
    large_actuator: bool
    """True where the joint is driven by the large actuator (joints 1-4)."""


_S = 0.7071068
BASE = LinkParams(
    "base_link", "world", (0, 0, 0), (1, 0, 0, 0), None, None, 1.697,
    (-0.000648, -0.000166, 0.084487), (0.999294, 0.00139618, -0.0118387, 0.035636),
    (0.00462407, 0.00449437, 0.00207755), True,
)
"""The base link sits on the base force/torque sensor (the mount)."""

ARM: tuple[LinkParams, ...] = (
    LinkParams(
        "shoulder_link", "base_link", (0, 0, 0.15643), (0, 1, 0, 0), "joint_1", None, 1.3773,
        (-0.000023, -0.010364, -0.07336), (0.707051, 0.0451246, -0.0453544, 0.704263),
        (0.00488868, 0.00457, 0.00135132), True,
    ),
    LinkParams(
        "half_arm_1_link", "shoulder_link", (0, 0.005375, -0.12838), (_S, _S, 0, 0), "joint_2",
        2.24, 1.1636, (-0.000044, -0.09958, -0.013278),
        (0.482348, 0.516286, -0.516862, 0.483366), (0.0113017, 0.011088, 0.00102532), True,
    ),
    LinkParams(
        "half_arm_2_link", "half_arm_1_link", (0, -0.21038, -0.006375), (_S, -_S, 0, 0),
        "joint_3", None, 1.1636, (-0.000044, -0.006641, -0.117892),
        (0.706144, 0.0213722, -0.0209128, 0.707437), (0.0111633, 0.010932, 0.00100671), True,
    ),
    LinkParams(
        "forearm_link", "half_arm_2_link", (0, 0.006375, -0.21038), (_S, _S, 0, 0), "joint_4",
        2.57, 0.9302, (-0.000018, -0.075478, -0.015006),
        (0.483678, 0.515961, -0.515859, 0.483455), (0.00834839, 0.008147, 0.000598606), True,
    ),
    LinkParams(
        "spherical_wrist_1_link", "forearm_link", (0, -0.20843, -0.006375), (_S, -_S, 0, 0),
        "joint_5", None, 0.6781, (0.000001, -0.009432, -0.063883),
        (0.703558, 0.0707492, -0.0707492, 0.703558), (0.00165901, 0.001596, 0.000346988), False,
    ),
    LinkParams(
        "spherical_wrist_2_link", "spherical_wrist_1_link", (0, 0.00017505, -0.10593),
        (_S, _S, 0, 0), "joint_6", 2.09, 0.6781, (0.000001, -0.045483, -0.00965),
        (0.44426, 0.550121, -0.550121, 0.44426), (0.00170087, 0.001641, 0.00035013), False,
    ),
    LinkParams(
        "bracelet_link", "spherical_wrist_2_link", (0, -0.10593, -0.00017505), (_S, -_S, 0, 0),
        "joint_7", None, 0.5, (0.000281, 0.011402, -0.029798),
        (0.394358, 0.596779, -0.577293, 0.393789), (0.000657336, 0.000587019, 0.000320645),
        False,
    ),
)
"""The seven moving links, base to tip; joint i drives ARM[i-1]."""

TOOL_FRAME = ("end_effector_link", "bracelet_link", (0.0, 0.0, -0.061525), (0.0, 1.0, 0.0, 0.0))
"""Fixed tool frame (name, parent, pos, quat)."""

TORQUE_LIMIT = {True: 105.0, False: 52.0}
"""Saturation torque (N m) of the large / small actuator, used only as a simulation bound."""

VELOCITY_LIMIT = {True: 1.3963, False: 1.2218}
"""Joint speed limit (rad/s) of the large / small actuator (vendor figures: 80 and 70 deg/s)."""

CONTINUOUS_SAMPLING_LIMIT = 3.14159
"""Range (rad, symmetric) used for joints without a mechanical stop when sampling poses."""

