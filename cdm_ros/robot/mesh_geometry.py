"""Exact geometry of closed, watertight triangle meshes, vectorised with numpy.

A mesh is a `TriangleMesh`: vertices (V, 3) float64 in metres, in whatever frame the caller
uses (link meshes are in their link frame), and faces (F, 3) int64 vertex indices ordered
counter-clockwise seen from outside, so that the right-hand rule gives the outward normal.

Contents:
- Wavefront OBJ input/output (`load_obj`, `save_obj`), minimal and byte-deterministic.
- Per-face quantities (`face_normals`, `face_areas`), `surface_area`, signed `volume`,
  `is_watertight`.
- `sample_surface`: area-uniform surface samples with their outward normals.
The exact distance queries are in `mesh_distance` (`MeshDistance`, `NearSurfaces`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "TriangleMesh",
    "face_areas",
    "face_normals",
    "is_watertight",
    "load_obj",
    "sample_surface",
    "save_obj",
    "surface_area",
    "volume",
]


# --------------------------------------------------------------------------------------
# Mesh container and OBJ input/output
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TriangleMesh:
    """A triangle mesh: vertices (V, 3) float64 in metres, faces (F, 3) int64.

    Faces index `vertices` (0-based) and are ordered counter-clockwise seen from outside.
    The arrays are copied on construction and made read-only, so a mesh can be shared
    (and cached data derived from it stays valid). Equality is identity (`eq=False`):
    element-wise array comparison has no single truth value.
    """

    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self) -> None:
        vertices = np.array(self.vertices, dtype=np.float64, copy=True)
        faces = np.array(self.faces, dtype=np.int64, copy=True)
        if faces.size == 0:
            faces = faces.reshape(0, 3)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise ValueError(f"vertices must be (V, 3), got {vertices.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"faces must be (F, 3), got {faces.shape}")
        if not np.all(np.isfinite(vertices)):
            raise ValueError("vertices must be finite")
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise ValueError("face index out of range")
        vertices.setflags(write=False)
        faces.setflags(write=False)
        # frozen dataclass: bypass __setattr__ to store the validated copies
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "faces", faces)

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3): the corner positions of every face, m."""
        return self.vertices[self.faces]

    @classmethod
    def load_obj(cls, path: str | os.PathLike) -> TriangleMesh:
        """Read a Wavefront OBJ file; see the module-level `load_obj`."""
        return load_obj(path)

    def save_obj(self, path: str | os.PathLike, decimals: int = 6) -> None:
        """Write this mesh as Wavefront OBJ; see the module-level `save_obj`."""
        save_obj(self, path, decimals=decimals)


def load_obj(path: str | os.PathLike) -> TriangleMesh:
    """Read the vertices and faces of a Wavefront OBJ file.

    Reads `v x y z` (extra components such as w or colours are ignored) and `f` lines whose
    entries may be `i`, `i/t`, `i//n` or `i/t/n`, 1-based or negative (relative to the last
    vertex read). Polygons with more than three corners are fan-triangulated. Everything
    else (`vn`, `vt`, comments, groups, materials) is ignored.
    """
    vertices: list[list[float]] = []
    faces: list[list[int]] = []
    with open(path, encoding="utf-8") as stream:
        for line_no, line in enumerate(stream, start=1):
            tokens = line.split("#", 1)[0].split()
            if not tokens:
                continue
            if tokens[0] == "v":
                if len(tokens) < 4:
                    raise ValueError(f"{path}:{line_no}: vertex needs three coordinates")
                vertices.append([float(t) for t in tokens[1:4]])
            elif tokens[0] == "f":
                if len(tokens) < 4:
                    raise ValueError(f"{path}:{line_no}: face needs three vertices")
                corners = []
                for token in tokens[1:]:
                    index = int(token.split("/", 1)[0])
                    # OBJ indices are 1-based; negative ones count back from the last vertex
                    corners.append(index - 1 if index > 0 else len(vertices) + index)
                faces.extend([corners[0], corners[i], corners[i + 1]]
                             for i in range(1, len(corners) - 1))
    return TriangleMesh(np.array(vertices, dtype=np.float64).reshape(-1, 3),
                        np.array(faces, dtype=np.int64).reshape(-1, 3))


def save_obj(mesh: TriangleMesh, path: str | os.PathLike, decimals: int = 6) -> None:
    """Write `mesh` as a minimal Wavefront OBJ: `v x y z` lines then `f i j k` (1-based).

    Coordinates are written with exactly `decimals` digits after the point, so the file
    bytes depend only on the arrays (no timestamps, '\\n' line endings, ASCII) and a load
    reproduces the vertices to within half a unit in the last written digit.
    """
    fmt = f"v {{:.{decimals}f}} {{:.{decimals}f}} {{:.{decimals}f}}\n"
    lines = [fmt.format(*v) for v in mesh.vertices.tolist()]
    lines += [f"f {a} {b} {c}\n" for a, b, c in (mesh.faces + 1).tolist()]
    Path(path).write_bytes("".join(lines).encode("ascii"))


# --------------------------------------------------------------------------------------
# Per-face quantities and global properties
# --------------------------------------------------------------------------------------


def _face_cross(mesh: TriangleMesh) -> np.ndarray:
    """(F, 3): (b - a) x (c - a); its length is twice the face area, direction outward."""
    tri = mesh.triangles
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def unit_rows(vectors: np.ndarray) -> np.ndarray:
    """Unit vectors along the rows of `vectors` (..., 3); zero rows stay zero."""
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return np.divide(vectors, norm, out=np.zeros_like(vectors), where=norm > 0)


def face_normals(mesh: TriangleMesh) -> np.ndarray:
    """(F, 3) unit outward normals (right-hand rule over a, b, c); zero for degenerate faces."""
    return unit_rows(_face_cross(mesh))


def face_areas(mesh: TriangleMesh) -> np.ndarray:
    """(F,) face areas, m^2."""
    return 0.5 * np.linalg.norm(_face_cross(mesh), axis=1)


def surface_area(mesh: TriangleMesh) -> float:
    """Total surface area, m^2."""
    return float(face_areas(mesh).sum())


def volume(mesh: TriangleMesh) -> float:
    """Signed enclosed volume, m^3: positive for outward (counter-clockwise) orientation.

    Sum of the signed tetrahedra (origin, a, b, c); exact for a closed mesh. The vertices are
    first shifted to their mean so that the tetrahedra stay small (less cancellation) for a
    mesh far from the origin; the sum does not depend on the apex for a closed mesh.
    """
    tri = mesh.triangles - mesh.vertices.mean(axis=0) if mesh.n_vertices else mesh.triangles
    return float(np.einsum("ij,ij->", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0)


def is_watertight(mesh: TriangleMesh) -> bool:
    """True if the mesh is closed and consistently oriented.

    Every directed edge (a -> b) of the faces appears exactly once and its reverse (b -> a)
    appears exactly once too: then every undirected edge is shared by exactly two faces that
    traverse it in opposite directions. Faces that repeat a vertex make it False.
    """
    faces = mesh.faces
    if len(faces) == 0:
        return False
    if np.any((faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2])
              | (faces[:, 2] == faces[:, 0])):
        return False
    n = np.int64(mesh.n_vertices)
    tail = faces.ravel()
    head = faces[:, [1, 2, 0]].ravel()
    forward = np.sort(tail * n + head)
    if np.any(forward[1:] == forward[:-1]):
        return False  # a directed edge used twice: non-manifold or inconsistent orientation
    backward = np.sort(head * n + tail)
    return bool(np.array_equal(forward, backward))


def sample_surface(mesh: TriangleMesh, n: int, rng: np.random.Generator | int | None,
                   face_mask: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw `n` points uniformly by area on the mesh surface.

    face_mask: optional (F,) bool; only faces where it is True are sampled (e.g. to leave out
    faces covered by a neighbouring link). Faces are drawn with probability proportional to
    area, then a point uniformly inside the face with the square-root trick:
    p = (1 - sqrt(r1)) a + sqrt(r1) (1 - r2) b + sqrt(r1) r2 c, r1, r2 ~ U[0, 1).
    Returns points (n, 3) m, outward unit normals of their faces (n, 3), face indices (n,).
    """
    rng = np.random.default_rng(rng)
    weights = face_areas(mesh)
    if face_mask is not None:
        face_mask = np.asarray(face_mask, dtype=bool)
        if face_mask.shape != weights.shape:
            raise ValueError(f"face_mask must be ({mesh.n_faces},), got {face_mask.shape}")
        weights = np.where(face_mask, weights, 0.0)
    total = weights.sum()
    if not total > 0:
        raise ValueError("no face with positive area to sample from")
    face = rng.choice(len(weights), size=n, p=weights / total)
    points = point_in_triangles(mesh.triangles[face], rng)
    return points, face_normals(mesh)[face], face.astype(np.int64)


def point_in_triangles(tri: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One point uniformly inside each triangle (n, 3, 3): the square-root trick."""
    r1, r2 = rng.random((2, len(tri)))
    s = np.sqrt(r1)
    return ((1.0 - s)[:, None] * tri[:, 0] + (s * (1.0 - r2))[:, None] * tri[:, 1]
            + (s * r2)[:, None] * tri[:, 2])
