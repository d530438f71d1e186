"""The outer shell a hand can touch, derived from Kinova's CAD meshes of the Gen3.

Kinova's STL files (`description/meshes/kinova/`, BSD-3, their LICENSE beside them) are
CAD exports: inner walls and cavities included, some not closed (slits about 0.5 mm wide
in spherical_wrist_1_link and the vision bracelet). What a contact can touch is the outer
boundary of the region that the outside air cannot enter. Per link:

1. Unsigned distance u(x) to Kinova's triangles on a regular grid (`GRID_SPACING`):
   exact (`MeshDistance`) within a few cells of the surface, from dense surface samples
   farther out (only its sign of "far" matters there).
2. Outside air: the cells with u > `BLOCK_RADIUS` connected to the grid's border (a flood
   fill; a ball of that radius cannot pass a slit narrower than 2 * BLOCK_RADIUS), then
   grown back toward the surface by BLOCK_RADIUS (a distance transform), so the air
   reaches everywhere a ball can roll. Cavities and inner walls stay inside.
3. The field f = u - OFFSET in the air, -|u - OFFSET| elsewhere, and marching cubes at
   f = 0: the shell lies OFFSET outside Kinova's outer surface (a linear interpolation
   of a true distance, so accurate to a fraction of a cell), closed and watertight by
   construction (f > 0 on the grid's border); the largest component is kept.
4. Quadric edge-collapse decimation with topology preserved (pymeshlab) to
   `SHELL_FACES` faces, which keeps the mesh watertight and exact distance queries and
   sampling fast; the result is held to Kinova's surface by `shell_error`.
Why a volume and not a repair of the STL: hole filling cannot tell an inner wall from
an outer one, and the outer area is only about 40 % of the STL's; the air flood fill
answers exactly the question "can a hand get there". Deterministic: same inputs, same
bytes (fixed grids, seeds and single-threaded steps).

`convex_pieces` splits a shell into convex hulls (CoACD, fixed seed) for MuJoCo's
self-collision check, which would otherwise use each mesh's single convex hull.
Generation-time only (scikit-image, pymeshlab, coacd: the `dev` extra); loading the
robot never imports this module.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from cdm_ros.robot.mesh_distance import MeshDistance
from cdm_ros.robot.mesh_geometry import (
    TriangleMesh,
    is_watertight,
    sample_surface,
    surface_area,
    volume,
)

GRID_SPACING = 0.8e-3
"""Marching-cubes cell (m): below the issue's 1 mm bound; 2-3 M grid nodes per link."""
OFFSET = 0.25e-3
"""Distance of the shell outside Kinova's surface (m): a positive level keeps the zero
crossing between two nodes of true distance, away from the surface's own kinks."""
BLOCK_RADIUS = 1.5e-3
"""Radius of the ball the outside air is made of (m): closes the STL's 0.5 mm slits and
any gap under 3 mm (no fingertip enters one)."""
EXACT_BAND = 3.0
"""Cells from the surface within which the distance is computed exactly."""
SAMPLE_SPACING = 0.3e-3
"""Spacing of the surface samples for the far-field distance (m)."""
SHELL_FACES = 16000
"""Faces per decimated shell."""
CONVEX_THRESHOLD = 0.04
"""CoACD concavity threshold (its units: relative to the mesh size)."""
CONVEX_MAX_PIECES = 8
CONVEX_INPUT_FACES = 4000
"""CoACD runs on a coarser copy of the shell (its cost grows with the faces)."""


def load_stl(path: str | Path) -> TriangleMesh:
    """A binary STL as a TriangleMesh (m; vertices merged where bit-identical)."""
    data = Path(path).read_bytes()
    (n,) = struct.unpack_from("<I", data, 80)
    if len(data) < 84 + 50 * n:
        raise ValueError(f"{path}: truncated binary STL ({n} triangles announced)")
    rec = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    tri = np.frombuffer(data, dtype=rec, count=n, offset=84)["v"].astype(np.float64)
    vertices, inverse = np.unique(tri.reshape(-1, 3), axis=0, return_inverse=True)
    faces = inverse.reshape(-1, 3).astype(np.int64)
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & \
        (faces[:, 0] != faces[:, 2])
    return TriangleMesh(vertices, faces[keep])


def _grid(lo: np.ndarray, hi: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Grid origin (3,) and node counts (3,) covering [lo, hi] with a margin, shifted off
    round numbers (a flat face exactly on grid nodes gives non-manifold cubes)."""
    origin = lo - (EXACT_BAND + 2) * h - 0.37 * h
    counts = np.ceil((hi + (EXACT_BAND + 2) * h - origin) / h).astype(int) + 1
    return origin, counts


def unsigned_distance_grid(mesh: TriangleMesh, origin: np.ndarray, counts: np.ndarray,
                           h: float) -> np.ndarray:
    """u (counts) m: distance of each grid node to the mesh's triangles; exact within
    EXACT_BAND cells, otherwise at least that far (from dense surface samples)."""
    axes = [origin[k] + h * np.arange(counts[k]) for k in range(3)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    n_samples = int(surface_area(mesh) / SAMPLE_SPACING**2)
    samples = sample_surface(mesh, n_samples, np.random.default_rng(0))[0]
    far = (EXACT_BAND + 1) * h
    u, _ = cKDTree(samples).query(nodes, distance_upper_bound=far)
    u = np.minimum(u, far)
    band = np.flatnonzero(u < EXACT_BAND * h)
    exact = MeshDistance(mesh, require_watertight=False)
    u[band] = np.abs(exact.query(nodes[band])[0])
    return u.reshape(counts)


def ball_centres(clearance: np.ndarray, radius: float) -> np.ndarray:
    """(counts) bool: where the centre of a ball of `radius` (m) can go coming in from
    the grid's border. clearance (counts) m: each node's distance to the nearest solid."""
    labels, _ = ndimage.label(clearance > radius)
    border = np.concatenate([labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(),
                             labels[:, :, [0, -1]].ravel()])
    return np.isin(labels, np.unique(border[border > 0]))


def ball_reach(clearance: np.ndarray, h: float, radius: float = BLOCK_RADIUS) -> np.ndarray:
    """(counts) bool: grid nodes that such a ball covers (`ball_centres`, grown by its
    radius)."""
    centres = ball_centres(clearance, radius)
    return ndimage.distance_transform_edt(~centres, sampling=h) <= radius + 0.5 * h


def outside_air(u: np.ndarray, h: float) -> np.ndarray:
    """(counts) bool: nodes more than OFFSET from the CAD surface that the outside air
    (a ball of BLOCK_RADIUS) reaches. u: unsigned distance to the CAD triangles (m)."""
    return (u > OFFSET) & ball_reach(u, h)


def _largest_component(mesh: TriangleMesh) -> TriangleMesh:
    """The connected component (by shared vertices) of largest volume."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = mesh.faces
    n = len(mesh.vertices)
    rows = np.concatenate([f[:, 0], f[:, 1]])
    cols = np.concatenate([f[:, 1], f[:, 2]])
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    face_label = label[f[:, 0]]
    best, best_volume = None, -np.inf
    for lab in np.unique(face_label):
        part = _compact(mesh.vertices, f[face_label == lab])
        v = volume(part)
        if v > best_volume:
            best, best_volume = part, v
    return best


def _compact(vertices: np.ndarray, faces: np.ndarray) -> TriangleMesh:
    used, inverse = np.unique(faces.ravel(), return_inverse=True)
    return TriangleMesh(vertices[used], inverse.reshape(-1, 3).astype(np.int64))


def outer_shell(mesh: TriangleMesh, h: float = GRID_SPACING) -> TriangleMesh:
    """Watertight outer shell (marching cubes, not decimated) of a CAD mesh, same frame."""
    from skimage.measure import marching_cubes  # generation-time dependency only

    origin, counts = _grid(mesh.vertices.min(axis=0), mesh.vertices.max(axis=0), h)
    u = unsigned_distance_grid(mesh, origin, counts, h)
    air = outside_air(u, h)
    field = np.where(air, u - OFFSET, -np.abs(u - OFFSET))
    field[field == 0.0] = -1e-12  # a node exactly on the level makes a degenerate cube
    verts, faces, _, _ = marching_cubes(field, level=0.0, spacing=(h, h, h),
                                        method="lewiner", allow_degenerate=False)
    shell = TriangleMesh(verts.astype(np.float64) + origin, faces.astype(np.int64))
    shell = _largest_component(shell)
    if volume(shell) < 0:
        shell = TriangleMesh(shell.vertices, shell.faces[:, ::-1].copy())
    return shell


def decimate(mesh: TriangleMesh, faces: int) -> TriangleMesh:
    """Quadric edge collapse to `faces` faces, topology preserved (stays watertight)."""
    import pymeshlab  # generation-time dependency only

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(mesh.vertices, mesh.faces.astype(np.int32)))
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(faces), preservetopology=True, preservenormal=True,
        optimalplacement=True, planarquadric=True, qualitythr=0.3)
    out = ms.current_mesh()
    result = _compact(np.asarray(out.vertex_matrix(), dtype=np.float64),
                      np.asarray(out.face_matrix(), dtype=np.int64))
    if not is_watertight(result):
        raise RuntimeError("decimation broke the shell's watertightness")
    if volume(result) < 0:
        result = TriangleMesh(result.vertices, result.faces[:, ::-1].copy())
    return result


def derive_shell(stl_path: str | Path, faces: int = SHELL_FACES) -> TriangleMesh:
    """Kinova's STL -> the decimated, watertight outer shell (link frame, m)."""
    return decimate(outer_shell(load_stl(stl_path)), faces)


@dataclass(frozen=True)
class ShellError:
    """Distance (m) from area-uniform points on the shell to Kinova's triangles."""

    mean: float
    p95: float
    max: float


def shell_error(shell: TriangleMesh, cad: TriangleMesh, n: int = 20000,
                seed: int = 0) -> ShellError:
    """How far the shell lies from Kinova's surface (the tests' and the card's figure)."""
    points = sample_surface(shell, n, np.random.default_rng(seed))[0]
    d = np.abs(MeshDistance(cad, require_watertight=False).query(points)[0])
    return ShellError(float(d.mean()), float(np.percentile(d, 95)), float(d.max()))


def convex_pieces(shell: TriangleMesh, seed: int = 0) -> list[TriangleMesh]:
    """Convex pieces (CoACD) whose union approximates the shell's solid, same frame."""
    import coacd  # generation-time dependency only

    coarse = decimate(shell, CONVEX_INPUT_FACES)
    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(coarse.vertices, coarse.faces),
                            threshold=CONVEX_THRESHOLD, max_convex_hull=CONVEX_MAX_PIECES,
                            preprocess_mode="off", seed=seed)
    return [TriangleMesh(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64))
            for v, f in parts]
