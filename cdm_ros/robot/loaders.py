"""Load the one Gen3 description into Pinocchio (estimation) and MuJoCo (simulation).

Both loaders read `description/gen3.urdf`; neither adds kinematics or inertia of its own.
The MuJoCo loader adds only what any simulation of this robot needs beyond the URDF: the
base force/torque sensor at the mount, joint torque sensors and the timestep; and it
collides each link's convex pieces (`description/meshes/convex/`) instead of the URDF's
collision shell, whose single convex hull MuJoCo would otherwise use. Actuators
belong to a controller and are added by the simulator (`cdm_ros.sim.simulator`).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from cdm_ros.constants import SIM_DT
from cdm_ros.robot import gen3_parameters as gp

DESCRIPTION_DIR = Path(__file__).resolve().parent / "description"
"""The committed description, written by `build_description` (`cdm generate-robot`)."""
URDF_NAME = "gen3.urdf"
URDF_PATH = DESCRIPTION_DIR / URDF_NAME
MESH_SUBDIR = "meshes"
CONVEX_SUBDIR = "meshes/convex"

KINOVA_SUBDIR = "meshes/kinova"

TOUCHABLE_NAME = "touchable.npz"
KINOVA_STL = {**{p.name: f"{p.name}.STL" for p in (gp.BASE, *gp.ARM)},
              "bracelet_link": "bracelet_with_vision_link.STL"}
"""Kinova's file for each body (the 7-DOF arm with the vision bracelet)."""
KINOVA_SOURCE = {"repository": "Kinovarobotics/ros2_kortex",
                 "path": "kortex_description/arms/gen3/7dof/meshes",
                 "commit": "29dca91166ed", "licence": "BSD-3-Clause"}

BASE_LINK = gp.BASE.name
LINK_NAMES: tuple[str, ...] = tuple(p.name for p in gp.ARM)
"""The seven moving links that can be touched, base to tip (link ids 0..6)."""
JOINT_NAMES: tuple[str, ...] = tuple(p.joint for p in gp.ARM)
"""joint_1 .. joint_7, in the order of q."""

FT_SITE = "base_ft"
"""MuJoCo site of the base force/torque sensor: at the mount, axes of base_link."""
FT_FORCE_SENSOR, FT_TORQUE_SENSOR = "base_ft_force", "base_ft_torque"


def joint_sampling_limits() -> np.ndarray:
    """(7, 2) joint ranges (rad) used to draw random configurations.

    The mechanical stops where a joint has one, +-CONTINUOUS_SAMPLING_LIMIT otherwise.
    """
    lim = [p.limit if p.limit is not None else gp.CONTINUOUS_SAMPLING_LIMIT for p in gp.ARM]
    return np.array([[-v, v] for v in lim])


def joint_has_stop() -> np.ndarray:
    """(7,) bool: which joints have mechanical stops (the others are continuous)."""
    return np.array([p.limit is not None for p in gp.ARM])


def torque_limits() -> np.ndarray:
    """(7,) actuator saturation torques (N m)."""
    return np.array([gp.TORQUE_LIMIT[p.large_actuator] for p in gp.ARM])


@lru_cache(maxsize=1)
def _pinocchio_model() -> pin.Model:
    return pin.buildModelFromUrdf(str(URDF_PATH))


def load_pinocchio() -> tuple[pin.Model, pin.Data]:
    """The fixed-base Pinocchio model (nq = nv = 7) and a fresh Data for it.

    The model's universe carries base_link's inertia; link frames are named as in the URDF.
    """
    model = _pinocchio_model()
    return model, model.createData()


def mujoco_spec(contacts: bool = False) -> mujoco.MjSpec:
    """The MjSpec built from the URDF plus sensors and actuators (not compiled).

    contacts: keep collision detection on (only used for self-collision checks; the
    contact scenarios apply forces directly and nothing collides).
    """
    spec = mujoco.MjSpec.from_file(str(URDF_PATH))
    spec.meshdir = str(DESCRIPTION_DIR)
    _collide_convex_pieces(spec)
    spec.compiler.fusestatic = False  # keep base_link: the F/T sensor sits between it and world
    spec.option.timestep = SIM_DT
    if not contacts:
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    # MuJoCo skips parent-child pairs except below a body welded to the world, so the
    # flush joint between base_link and shoulder_link needs an explicit exclusion.
    spec.add_exclude(bodyname1=BASE_LINK, bodyname2=LINK_NAMES[0])
    base = spec.body(BASE_LINK)
    base.add_site(name=FT_SITE, pos=[0.0, 0.0, 0.0])
    spec.add_sensor(name=FT_FORCE_SENSOR, type=mujoco.mjtSensor.mjSENS_FORCE,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname=FT_SITE)
    spec.add_sensor(name=FT_TORQUE_SENSOR, type=mujoco.mjtSensor.mjSENS_TORQUE,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname=FT_SITE)
    for name in JOINT_NAMES:
        # Link-side joint torque: what the actuators of this joint transmit to it.
        spec.add_sensor(name=f"{name}_torque", type=mujoco.mjtSensor.mjSENS_JOINTACTFRC,
                        objtype=mujoco.mjtObj.mjOBJ_JOINT, objname=name)
    return spec


def _collide_convex_pieces(spec: mujoco.MjSpec) -> None:
    """Replace every body's URDF geoms (the shell) by its convex pieces."""
    for name in (BASE_LINK, *LINK_NAMES):
        body = spec.body(name)
        for geom in list(body.geoms):
            spec.delete(geom)
        for k, path in enumerate(sorted((DESCRIPTION_DIR / CONVEX_SUBDIR).glob(f"{name}_*.obj"))):
            mesh = f"{name}_convex_{k}"
            spec.add_mesh(name=mesh, file=str(path.relative_to(DESCRIPTION_DIR)))
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh, group=3)
    for mesh in list(spec.meshes):  # the shells' assets, now unused
        if "_convex_" not in mesh.name:
            spec.delete(mesh)


def load_mujoco(contacts: bool = False) -> mujoco.MjModel:
    """Compiled MuJoCo model of the Gen3 with base F/T and joint torque sensors."""
    return mujoco_spec(contacts).compile()


def sensor_slices(model: mujoco.MjModel) -> dict[str, slice]:
    """Where each sensor's values sit in `MjData.sensordata`, by sensor name."""
    out = {}
    for i in range(model.nsensor):
        adr, dim = int(model.sensor_adr[i]), int(model.sensor_dim[i])
        out[mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SENSOR, i)] = slice(adr, adr + dim)
    return out
