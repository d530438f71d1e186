"""Generate the Gen3 robot description: `gen3.urdf` and one watertight mesh per link.

The URDF is written from `gen3_parameters.py` (the only copy of the kinematics and
inertias). Each link surface is designed here: the actuator housings at the link's two
joints (cylinders coaxial with the joint axes, split at the joint's interface plane so
that neighbouring links meet flush) joined by a curved tube, smoothly blended. The surface
is the zero level set of that implicit shape, extracted with marching cubes, so every mesh
is closed and watertight and non-convex where tube meets housing.

Run `cdm generate-robot [--out DIR]`; the files are committed and a test regenerates them
and compares. Generation needs scikit-image (the `dev` extra); loading never does.
"""

from __future__ import annotations

import argparse
import itertools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cdm_ros.robot import gen3_parameters as gp
from cdm_ros.robot.mesh_geometry import TriangleMesh, save_obj, volume

DESCRIPTION_DIR = Path(__file__).resolve().parent / "description"
URDF_NAME = "gen3.urdf"
MESH_SUBDIR = "meshes"

GRID_SPACING = 0.003
"""Marching-cubes voxel size (m): surface detail and triangle count trade-off."""

BLEND_RADIUS = 0.008
"""Smooth-union radius (m) where the tube meets a housing: the fillet of the casting."""

CLEARANCE = 0.002
"""Radial clearance (m) kept between a link's tube and the neighbouring housing."""

TUBE_RADIUS_FRACTION = 0.82
"""Tube radius as a fraction of the smaller of the two housing radii."""


def quat_to_matrix(q: tuple[float, float, float, float]) -> np.ndarray:
    """Rotation matrix (3, 3) of a (w, x, y, z) quaternion (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_rpy(rot: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (fixed axes x, y, z) of a rotation matrix."""
    pitch = math.asin(max(-1.0, min(1.0, -rot[2, 0])))
    if abs(rot[2, 0]) < 1.0 - 1e-12:
        roll = math.atan2(rot[2, 1], rot[2, 2])
        yaw = math.atan2(rot[1, 0], rot[0, 0])
    else:  # gimbal lock: put everything in yaw
        roll, yaw = 0.0, math.atan2(-rot[0, 1], rot[1, 1])
    return roll, pitch, yaw


# --- implicit shapes (signed distance, negative inside), vectorised over points (N, 3) ---


@dataclass(frozen=True)
class Cylinder:
    """Capped cylinder around `axis` through `origin`, from `z0` to `z1` along the axis."""

    origin: np.ndarray
    axis: np.ndarray
    radius: float
    z0: float
    z1: float

    def sdf(self, p: np.ndarray) -> np.ndarray:
        rel = p - self.origin
        z = rel @ self.axis
        rho = np.linalg.norm(rel - z[:, None] * self.axis, axis=1)
        dx = rho - self.radius
        dz = np.maximum(self.z0 - z, z - self.z1)
        outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dz, 0.0))
        return outside + np.minimum(np.maximum(dx, dz), 0.0)


@dataclass(frozen=True)
class Tube:
    """Tube of constant radius along a quadratic Bezier curve a -> c -> b."""

    a: np.ndarray
    c: np.ndarray
    b: np.ndarray
    radius: float
    segments: int = 24

    def sdf(self, p: np.ndarray) -> np.ndarray:
        t = np.linspace(0.0, 1.0, self.segments + 1)[:, None]
        pts = (1 - t) ** 2 * self.a + 2 * (1 - t) * t * self.c + t**2 * self.b
        best = np.full(len(p), np.inf)
        for s0, s1 in itertools.pairwise(pts):
            seg = s1 - s0
            h = np.clip((p - s0) @ seg / (seg @ seg), 0.0, 1.0)
            best = np.minimum(best, np.linalg.norm(p - s0 - h[:, None] * seg, axis=1))
        return best - self.radius


def smooth_union(d1: np.ndarray, d2: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum: a fillet of radius about `k` where two shapes meet."""
    h = np.clip(0.5 + 0.5 * (d2 - d1) / k, 0.0, 1.0)
    return d2 * (1 - h) + d1 * h - k * h * (1 - h)


@dataclass(frozen=True)
class LinkShape:
    """A link surface: blended solids minus the neighbours' housing regions (link frame)."""

    solids: tuple
    keep_out: tuple
    hard: tuple = ()
    """Solids joined without blending (flanges whose edges must stay sharp)."""

    def sdf(self, p: np.ndarray) -> np.ndarray:
        d = self.solids[0].sdf(p)
        for solid in self.solids[1:]:
            d = smooth_union(d, solid.sdf(p), BLEND_RADIUS)
        for solid in self.hard:
            d = np.minimum(d, solid.sdf(p))
        for region in self.keep_out:
            d = np.maximum(d, -region.sdf(p))
        return d

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box (link frame) that contains the shape, with a margin."""
        pts = []
        for s in self.solids + self.hard:
            if isinstance(s, Cylinder):
                for z in (s.z0, s.z1):
                    centre = s.origin + z * s.axis
                    pts += [centre - s.radius, centre + s.radius]
            else:
                pts += [np.minimum(np.minimum(s.a, s.b), s.c) - s.radius,
                        np.maximum(np.maximum(s.a, s.b), s.c) + s.radius]
        pts = np.array(pts)
        return pts.min(axis=0) - 2 * GRID_SPACING, pts.max(axis=0) + 2 * GRID_SPACING


_EZ = np.array([0.0, 0.0, 1.0])
_ZERO = np.zeros(3)


def link_shapes() -> dict[str, LinkShape]:
    """The designed shape of every body (base_link and the seven arm links)."""
    shapes: dict[str, LinkShape] = {}
    first = gp.ARM[0]
    r0 = gp.ACTUATOR_RADIUS[True]
    top = first.pos[2]
    # The base: housing of actuator 1 up to the joint-1 interface, and a mounting flange.
    shapes["base_link"] = LinkShape(
        solids=(Cylinder(_ZERO, _EZ, r0, 0.0, top),),
        keep_out=(),
        hard=(Cylinder(_ZERO, _EZ, 0.055, 0.0, 0.012),),
    )
    for i, link in enumerate(gp.ARM):
        r_own = gp.ACTUATOR_RADIUS[link.large_actuator]
        h_own = gp.ACTUATOR_HALF_LENGTH[link.large_actuator]
        own = Cylinder(_ZERO, _EZ, r_own, -h_own, 0.0)
        keep_out = [Cylinder(_ZERO, _EZ, r_own + CLEARANCE, 0.0, 1.0)]
        if i + 1 == len(gp.ARM):  # bracelet: housing down to the tool interface flange
            tool_z = gp.TOOL_FRAME[2][2]
            shapes[link.name] = LinkShape(
                solids=(Cylinder(_ZERO, _EZ, r_own, tool_z + 0.012, 0.0),),
                keep_out=tuple(keep_out),
                hard=(Cylinder(_ZERO, _EZ, r_own - 0.004, tool_z, 0.0),),
            )
            continue
        child = gp.ARM[i + 1]
        p_child = np.array(child.pos, dtype=float)
        axis_child = quat_to_matrix(child.quat) @ _EZ
        r_child = gp.ACTUATOR_RADIUS[child.large_actuator]
        h_child = gp.ACTUATOR_HALF_LENGTH[child.large_actuator]
        distal = Cylinder(p_child, axis_child, r_child, 0.0, h_child)
        keep_out.append(Cylinder(p_child, axis_child, r_child + CLEARANCE, -1.0, 0.0))
        a = np.array([0.0, 0.0, -0.5 * h_own])
        b = p_child + 0.5 * h_child * axis_child
        corner = np.array([0.0, 0.0, b[2]])  # leave along the own axis, turn toward the child
        tube = Tube(a, corner, b, TUBE_RADIUS_FRACTION * min(r_own, r_child))
        shapes[link.name] = LinkShape(solids=(own, tube, distal), keep_out=tuple(keep_out))
    return shapes


def mesh_from_shape(shape: LinkShape) -> TriangleMesh:
    """Marching cubes on the shape's signed distance; outward-oriented, watertight."""
    from skimage.measure import marching_cubes  # generation-time dependency only

    lo, hi = shape.bounds()
    # Shift the grid off round numbers: a flat cap lying exactly on grid nodes (field == 0
    # there) makes marching cubes emit non-manifold edges.
    lo = lo - 0.37 * GRID_SPACING
    counts = np.ceil((hi - lo) / GRID_SPACING).astype(int) + 1
    axes = [lo[k] + GRID_SPACING * np.arange(counts[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    field = shape.sdf(grid).reshape(counts)
    verts, faces, _, _ = marching_cubes(field, level=0.0, spacing=(GRID_SPACING,) * 3,
                                        method="lewiner", allow_degenerate=False)
    mesh = TriangleMesh(verts.astype(np.float64) + lo, faces.astype(np.int64))
    if volume(mesh) < 0:
        mesh = TriangleMesh(mesh.vertices, mesh.faces[:, ::-1].copy())
    return mesh


_INERTIA_KEYS = {"ixx": (0, 0), "ixy": (0, 1), "ixz": (0, 2), "iyy": (1, 1), "iyz": (1, 2),
                 "izz": (2, 2)}


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def urdf_text(mesh_dir: str = MESH_SUBDIR) -> str:
    """The URDF of the Gen3 (fixed base), meshes referenced relative to the URDF."""

    def link_xml(p: gp.LinkParams) -> str:
        rot = quat_to_matrix(p.inertia_quat)
        full = rot @ np.diag(p.inertia_diag) @ rot.T
        inertia = " ".join(f'{k}="{float(full[i, j])!r}"' for k, (i, j) in _INERTIA_KEYS.items())
        mesh = f'<mesh filename="{mesh_dir}/{p.name}.obj"/>'
        return (
            f'  <link name="{p.name}">\n'
            f'    <inertial>\n'
            f'      <origin xyz="{_fmt(p.com)}" rpy="0 0 0"/>\n'
            f'      <mass value="{p.mass!r}"/>\n'
            f'      <inertia {inertia}/>\n'
            f'    </inertial>\n'
            f'    <visual><geometry>{mesh}</geometry></visual>\n'
            f'    <collision><geometry>{mesh}</geometry></collision>\n'
            f'  </link>\n'
        )

    def origin_xml(pos, quat) -> str:
        return f'<origin xyz="{_fmt(pos)}" rpy="{_fmt(matrix_to_rpy(quat_to_matrix(quat)))}"/>'

    parts = ['<?xml version="1.0"?>\n',
             "<!-- Generated by cdm_ros.robot.generate from gen3_parameters.py; do not edit. -->\n",
             '<robot name="gen3">\n', link_xml(gp.BASE)]
    for p in gp.ARM:
        large = p.large_actuator
        # Joints without a stop are written as revolute with +-2 pi (not "continuous")
        # so that Pinocchio keeps one coordinate per joint (nq = 7).
        limit = p.limit if p.limit is not None else 2 * math.pi
        parts.append(link_xml(p))
        parts.append(
            f'  <joint name="{p.joint}" type="revolute">\n'
            f'    <parent link="{p.parent}"/>\n    <child link="{p.name}"/>\n'
            f'    {origin_xml(p.pos, p.quat)}\n    <axis xyz="0 0 1"/>\n'
            f'    <limit lower="{-limit!r}" upper="{limit!r}" '
            f'effort="{gp.TORQUE_LIMIT[large]!r}" velocity="{gp.VELOCITY_LIMIT[large]!r}"/>\n'
            f'  </joint>\n'
        )
    name, parent, pos, quat = gp.TOOL_FRAME
    parts.append(f'  <link name="{name}"/>\n')
    parts.append(
        f'  <joint name="end_effector" type="fixed">\n'
        f'    <parent link="{parent}"/>\n    <child link="{name}"/>\n'
        f'    {origin_xml(pos, quat)}\n  </joint>\n'
    )
    parts.append("</robot>\n")
    return "".join(parts)


def generate(out_dir: Path = DESCRIPTION_DIR, verbose: bool = False) -> list[Path]:
    """Write gen3.urdf and meshes/<link>.obj into `out_dir`; returns the paths written."""
    out_dir = Path(out_dir)
    (out_dir / MESH_SUBDIR).mkdir(parents=True, exist_ok=True)
    written = []
    urdf = out_dir / URDF_NAME
    urdf.write_text(urdf_text())
    written.append(urdf)
    for name, shape in link_shapes().items():
        mesh = mesh_from_shape(shape)
        path = out_dir / MESH_SUBDIR / f"{name}.obj"
        save_obj(mesh, path)
        written.append(path)
        if verbose:
            print(f"{name}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces")
    return written


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=DESCRIPTION_DIR,
                        help="output folder (default: the package's robot description)")


def run(args: argparse.Namespace) -> int:
    for path in generate(args.out, verbose=True):
        print(f"wrote {path}")
    return 0
