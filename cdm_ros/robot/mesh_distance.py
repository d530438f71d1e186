"""Exact signed distance and closest points to closed triangle meshes, for batches of
points (`MeshDistance`), and the nearest of several meshes (`NearSurfaces`).

Method: a k-nearest-centroid seed, then an exact bounding-volume descent.

Signed distance follows Baerentzen & Aanaes (2005), "Signed distance computation using the
angle weighted pseudonormal": the sign of (p - c) . n, where c is the closest surface point
and n the pseudonormal of the feature (face interior, edge or vertex) that contains c, is
the sign of the distance for a closed, consistently oriented mesh. Negative is inside.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from cdm_ros.robot.mesh_geometry import (
    TriangleMesh,
    is_watertight,
    unit_rows,
)

__all__ = ["MeshDistance", "NearSurfaces", "QueryStats"]


# --------------------------------------------------------------------------------------
# Point-triangle closest points (Ericson, Real-Time Collision Detection, 5.1.5)
# --------------------------------------------------------------------------------------

# Region of the triangle that holds the closest point; these codes index the 7 feature
# pseudonormals stored per triangle ([face, vertex a, b, c, edge ab, bc, ca]).
REGION_FACE, REGION_A, REGION_B, REGION_C, REGION_AB, REGION_BC, REGION_CA = range(7)

# Rows of the packed per-triangle table `_Triangles.data` (12, T): corner a, edge vectors
# u = b - a and w = c - a, and the dot products u.u, w.w, u.w. Ericson's six dot products
# reduce to two per query (d1 = u.(p - a), d2 = w.(p - a)) plus these constants.
_AX, _AY, _AZ, _UX, _UY, _UZ, _WX, _WY, _WZ, _UU, _WW, _UW = range(12)


def _closest_on_triangles(px: np.ndarray, py: np.ndarray, pz: np.ndarray, data: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Closest points on triangles to points, element-wise with broadcasting.

    px, py, pz: query coordinates; data: (12, ...) packed triangle rows (see `_AX`...),
    broadcastable against the query shape. Returns the closest point's coordinates
    cx, cy, cz, the squared distance, and the region code (int8) of the closest feature.
    Voronoi regions are tested in Ericson's order (A, B, AB, C, CA, BC, then the face);
    assigning them in reverse order lets the earlier tests win, as in his branches.
    """
    ax, ay, az, ux, uy, uz, wx, wy, wz, uu, ww, uw = data
    qx, qy, qz = px - ax, py - ay, pz - az
    d1 = ux * qx + uy * qy + uz * qz
    d2 = wx * qx + wy * qy + wz * qz
    d3 = d1 - uu  # u . (p - b)
    d4 = d2 - uw  # w . (p - b)
    d5 = d1 - uw  # u . (p - c)
    d6 = d2 - ww  # w . (p - c)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    with np.errstate(divide="ignore", invalid="ignore"):
        # (s, t): closest point a + s u + t w; division by zero only happens in branches
        # that a non-degenerate triangle never selects, so the inf/nan are overwritten
        denom = va + vb + vc
        s = vb / denom
        t = vc / denom
        region = np.zeros(s.shape, dtype=np.int8)
        e_bc = d4 - d3
        f_bc = d5 - d6
        mask = (va <= 0) & (e_bc >= 0) & (f_bc >= 0)
        t_bc = e_bc / (e_bc + f_bc)
        s = np.where(mask, 1.0 - t_bc, s)
        t = np.where(mask, t_bc, t)
        region[mask] = REGION_BC
        mask = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        s = np.where(mask, 0.0, s)
        t = np.where(mask, d2 / ww, t)
        region[mask] = REGION_CA
        mask = (d6 >= 0) & (d5 <= d6)
        s = np.where(mask, 0.0, s)
        t = np.where(mask, 1.0, t)
        region[mask] = REGION_C
        mask = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        s = np.where(mask, d1 / uu, s)
        t = np.where(mask, 0.0, t)
        region[mask] = REGION_AB
        mask = (d3 >= 0) & (d4 <= d3)
        s = np.where(mask, 1.0, s)
        t = np.where(mask, 0.0, t)
        region[mask] = REGION_B
        mask = (d1 <= 0) & (d2 <= 0)
        s = np.where(mask, 0.0, s)
        t = np.where(mask, 0.0, t)
        region[mask] = REGION_A
    cx = ax + s * ux + t * wx
    cy = ay + s * uy + t * wy
    cz = az + s * uz + t * wz
    ex, ey, ez = cx - px, cy - py, cz - pz
    dist2 = ex * ex + ey * ey + ez * ez
    # a nan can only survive from a (near-)degenerate triangle; never let it win an argmin
    dist2[np.isnan(dist2)] = np.inf
    return cx, cy, cz, dist2, region


# --------------------------------------------------------------------------------------
# Exact signed distance
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Triangles:
    """Triangles packed for distance queries (T of them).

    data (12, T) packed rows (see `_AX`...); normals (T, 7, 3) unit pseudonormal of each
    region code; parent (T,) index of the mesh face; centroid (T, 3) m; radius (T,) m, the
    largest centroid-corner distance (the ball of that radius about the centroid holds the
    triangle); disk (8, T) rows: unit normal, its offset n . a, centroid and radius, for
    `_disk_bound2`.
    """

    data: np.ndarray
    normals: np.ndarray
    parent: np.ndarray
    centroid: np.ndarray
    radius: np.ndarray
    disk: np.ndarray

    @classmethod
    def build(cls, tri: np.ndarray, normals: np.ndarray, parent: np.ndarray) -> _Triangles:
        """tri (T, 3, 3) corners, normals (T, 7, 3), parent (T,)."""
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        u, w = b - a, c - a
        data = np.ascontiguousarray(np.concatenate(
            [a.T, u.T, w.T, [np.einsum("ij,ij->i", u, u), np.einsum("ij,ij->i", w, w),
                             np.einsum("ij,ij->i", u, w)]], axis=0))
        centroid = tri.mean(axis=1)
        radius = np.linalg.norm(tri - centroid[:, None], axis=2).max(axis=1)
        # The disk bound needs an accurate plane; for needle-like faces (normal error about
        # eps / sin(angle)) drop the plane term, leaving the (always valid) ball bound.
        n = np.array(normals[:, REGION_FACE])
        sin2 = (np.einsum("ij,ij->i", np.cross(u, w), np.cross(u, w))
                / np.maximum(data[_UU] * data[_WW], 1e-300))
        n[sin2 < 1e-8] = 0.0
        disk = np.ascontiguousarray(np.concatenate(
            [n.T, [np.einsum("ij,ij->i", n, a)], centroid.T, [radius]], axis=0))
        return cls(data, np.ascontiguousarray(normals), parent, centroid, radius, disk)

    def __len__(self) -> int:
        return len(self.parent)


def _disk_bound2(px: np.ndarray, py: np.ndarray, pz: np.ndarray, disk: np.ndarray
                 ) -> np.ndarray:
    """Squared lower bound of point-triangle distances, element-wise; disk (8, M) rows.

    A triangle lies in its plane inside the disk of its bounding radius about the
    centroid, so its distance is at least the distance to that disk: sqrt(h^2 + g^2), h the
    distance to the plane, g how far the point's projection lies outside the disk. Unlike
    the bounding ball this stays tight for points far above a nearly flat patch, where only
    the faces under the point can be closest.
    """
    nx, ny, nz, offset, cx, cy, cz, radius = disk
    h = nx * px + ny * py + nz * pz - offset
    dx, dy, dz = px - cx, py - cy, pz - cz
    h2 = h * h
    lateral = np.sqrt(np.maximum(dx * dx + dy * dy + dz * dz - h2, 0.0))
    gap = np.maximum(lateral - radius, 0.0)
    return h2 + gap * gap


def _bvh_order(centroid: np.ndarray, depth: int) -> np.ndarray:
    """Permutation of T centroids (T, 3) into an implicit, balanced binary tree.

    Node j of level l (0 <= l <= depth) holds the positions [j T // 2^l, (j + 1) T // 2^l)
    of the permuted order; each level splits every node at the median of its centroids
    along their widest axis. The ranges nest, so a node's children are 2j and 2j + 1.
    """
    n = len(centroid)
    order = np.arange(n)
    for level in range(depth):
        bounds = (np.arange(2**level + 1) * n) >> level
        node = np.repeat(np.arange(2**level), np.diff(bounds))
        c = centroid[order]
        extent = (np.maximum.reduceat(c, bounds[:-1], axis=0)
                  - np.minimum.reduceat(c, bounds[:-1], axis=0))
        key = c[np.arange(n), np.argmax(extent, axis=1)[node]]
        order = order[np.lexsort((key, node))]
    return order


def _node_bounds(tri: np.ndarray, cross: np.ndarray, depth: int) -> list[np.ndarray]:
    """Bounding cylinders of the BVH nodes, per level (root first): (9, 2^l) arrays.

    tri (T, 3, 3) corners in BVH order; cross (T, 3) their (b - a) x (c - a). Each node's
    faces lie in a finite cylinder about its mean normal: rows axis n (3), centre c (3,
    the centre of the node's box), the interval [lo, hi] of n . (x - c) and the radius
    about the axis. A nearly flat patch fills a thin cylinder (a thick disk), which bounds
    its distance far better than a box or a ball when the point is above the patch; at the
    coarse levels (closed parts, no mean normal) it degrades to a ball-like bound. Every
    bound is widened by a relative 1e-12 so that rounding cannot make it exclude a face.
    """
    n = len(tri)
    out = []
    for level in range(depth + 1):
        bounds = (np.arange(2**level + 1) * n) >> level
        starts = bounds[:-1]
        node = np.repeat(np.arange(2**level), np.diff(bounds))
        lo = np.minimum.reduceat(tri.min(axis=1), starts, axis=0)
        hi = np.maximum.reduceat(tri.max(axis=1), starts, axis=0)
        centre = 0.5 * (lo + hi)
        axis = unit_rows(np.add.reduceat(cross, starts, axis=0))
        axis[np.linalg.norm(axis, axis=1) == 0] = (0.0, 0.0, 1.0)  # any axis is valid
        rel = tri - centre[node, None]
        along = np.einsum("tkj,tj->tk", rel, axis[node])
        across2 = np.einsum("tkj,tkj->tk", rel, rel) - along**2
        lo_n = np.minimum.reduceat(along.min(axis=1), starts)
        hi_n = np.maximum.reduceat(along.max(axis=1), starts)
        radius = np.sqrt(np.maximum(np.maximum.reduceat(across2.max(axis=1), starts), 0.0))
        tol = 1e-12 * (np.linalg.norm(hi - lo, axis=1) + np.abs(centre).max(axis=1)) + 1e-300
        out.append(np.ascontiguousarray(np.concatenate(
            [axis.T, centre.T, [lo_n - tol, hi_n + tol, radius + tol]], axis=0)))
    return out


@dataclass
class QueryStats:
    """Counters of how `MeshDistance.query` resolved its points (cumulative).

    n_queries: points queried; n_certified: answered by the k-nearest-centroid certificate
    alone; n_descended: resolved by the exact BVH descent. Both ways are exact; there is
    no O(F) fallback (only `query_exhaustive` tests every face).
    """

    n_queries: int = 0
    n_certified: int = 0
    n_descended: int = 0

    @property
    def descent_rate(self) -> float:
        return self.n_descended / max(self.n_queries, 1)


class MeshDistance:
    """Exact signed distance to a closed, consistently oriented triangle mesh.

    Built once per mesh; `query` then answers batches of points given in the mesh's frame
    (m). Precomputed: unit face normals, the undirected edge list and each face's three
    edges, edge pseudonormals (normalised sum of the two adjacent face normals),
    angle-weighted vertex pseudonormals, a cKDTree over the face centroids with each face's
    bounding radius, and a bounding-volume hierarchy (BVH) over the faces.

    Search, per point, exact in every case:
    1. The k nearest centroids (cKDTree) are tested exactly (Ericson's closest point on a
       triangle), which gives the distance to an actual face: an upper bound d_best.
       Every other face is at least (distance to the k-th centroid) - r_max away, r_max
       being the largest bounding radius, so d_best is exact if it is no more than that.
    2. Otherwise the point descends the BVH: all such points at once, level by level, a
       node is opened only if its bounding cylinder is nearer than d_best, and the faces
       of the surviving leaves are tested exactly (after a cheap per-face disk bound).
       A node that is not opened holds no face nearer than d_best, so the result is exact.
    The certificate of step 1 needs the k-th centroid beyond d_best + r_max, which fails
    for most points farther than a few triangle sizes from the surface (most of the
    points within 5 cm of a 10k-face mesh, even with k = 32:
    docs/eval/settings.md#closest-point-certificate); the descent costs about the
    same as testing 32 faces, whatever the distance. Hence the default k = 1: step 1 only
    seeds the bound, and nearly every point descends. `stats` counts both paths;
    `query_exhaustive` tests all faces (the reference the tests compare against).

    Sign: by the pseudonormal of the closest feature (face interior: face normal; edge:
    edge pseudonormal; vertex: angle-weighted vertex pseudonormal), negative inside.
    A point whose closest point lies on an edge or vertex ties between faces; the faces
    share that feature and its pseudonormal, so the sign does not depend on the winner.
    Faces of zero area are skipped (in a closed mesh their points lie on neighbouring
    faces' edges). Accuracy: distances and closest points are exact up to rounding
    (about 1e-16 m for points near a link-sized mesh, relatively ~1e-13 far away).
    """

    def __init__(self, mesh: TriangleMesh, k: int = 1, leaf_size: int = 4,
                 require_watertight: bool = True, chunk_size: int = 1024,
                 workers: int = 1) -> None:
        """mesh: the closed mesh. k: nearest centroids tested per point in step 1
        (k = min(32, F) and more makes the certificate hold for points very close to the
        surface, but was slower overall: docs/eval/settings.md#closest-point-certificate).
        leaf_size: least faces per BVH leaf.
        require_watertight: raise ValueError for an open or inconsistently oriented mesh,
        where the sign has no meaning. chunk_size: points per internal batch (bounds the
        memory and keeps temporaries cache-sized). workers: cKDTree threads (-1: all cores;
        threads only pay off for large chunks).
        """
        if mesh.n_faces == 0:
            raise ValueError("mesh has no faces")
        if require_watertight and not is_watertight(mesh):
            raise ValueError("mesh is not watertight and consistently oriented")
        self.mesh = mesh
        self.workers = workers
        self.chunk_size = int(chunk_size)
        self.stats = QueryStats()
        # (point, face) pairs evaluated at once by `query_exhaustive`
        self._pair_budget = 1 << 16
        # (point, node) pairs the BVH descent may hold before it splits the batch: only
        # points nearly equidistant from much of the surface (a sphere's centre) get there
        self._max_pairs = 1 << 20

        vertices, faces = mesh.vertices, mesh.faces
        tri = mesh.triangles
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.face_normals = unit_rows(cross)
        self.centroids = tri.mean(axis=1)
        self.circumradius = np.linalg.norm(tri - self.centroids[:, None], axis=2).max(axis=1)

        # undirected edges; face_edges[f, j] is the edge from corner j to corner j + 1
        n_v = np.int64(len(vertices))
        tail, head = faces, faces[:, [1, 2, 0]]
        keys = np.minimum(tail, head) * n_v + np.maximum(tail, head)
        unique_keys, inverse = np.unique(keys.ravel(), return_inverse=True)
        self.edges = np.stack([unique_keys // n_v, unique_keys % n_v], axis=1)
        self.face_edges = inverse.reshape(-1, 3)
        edge_sum = np.stack(
            [np.bincount(inverse, weights=np.repeat(self.face_normals[:, i], 3),
                         minlength=len(unique_keys)) for i in range(3)], axis=1)
        self.edge_normals = unit_rows(edge_sum)

        # angle-weighted vertex pseudonormals: sum over incident faces of angle * normal
        angles = np.empty(faces.shape)
        for j in range(3):
            e1 = tri[:, (j + 1) % 3] - tri[:, j]
            e2 = tri[:, (j + 2) % 3] - tri[:, j]
            angles[:, j] = np.arctan2(np.linalg.norm(np.cross(e1, e2), axis=1),
                                      np.einsum("ij,ij->i", e1, e2))
        vertex_sum = np.stack(
            [np.bincount(faces.ravel(), weights=(angles * self.face_normals[:, i, None]).ravel(),
                         minlength=len(vertices)) for i in range(3)], axis=1)
        self.vertex_normals = unit_rows(vertex_sum)

        # (F, 7, 3) pseudonormal per region code: face, vertices a, b, c, edges ab, bc, ca
        feature_normals = np.concatenate([self.face_normals[:, None],
                                          self.vertex_normals[faces],
                                          self.edge_normals[self.face_edges]], axis=1)

        # Degenerate (zero-area) faces are left out of the search: in a closed mesh such a
        # face is a segment on its neighbours' edges, so it adds no surface points.
        u, w = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        sin2 = np.einsum("ij,ij->i", cross, cross) / np.maximum(
            np.einsum("ij,ij->i", u, u) * np.einsum("ij,ij->i", w, w), 1e-300)
        keep = np.flatnonzero(sin2 > 1e-24)
        if len(keep) == 0:
            raise ValueError("mesh has no face with positive area")
        # the search triangles, permuted into BVH order so that leaves are index ranges
        n_t = len(keep)
        depth = int(np.floor(np.log2(n_t / leaf_size))) if n_t >= 2 * leaf_size else 0
        keep = keep[_bvh_order(self.centroids[keep], depth)]
        self._tris = _Triangles.build(tri[keep], feature_normals[keep], keep)
        self._leaf_bounds = (np.arange(2**depth + 1) * n_t) >> depth
        self._leaf_width = int(np.diff(self._leaf_bounds).max())
        self._nodes = _node_bounds(tri[keep], cross[keep], depth)

        self.max_circumradius = float(self._tris.radius.max())
        self._tree = cKDTree(self._tris.centroid)
        self._k = int(min(max(k, 1), n_t))
        # Certificate slack: r_max plus a few ulps so that rounding in the distances can
        # only make a certificate fail (and the point take the exact BVH path), never pass
        # wrongly.
        self._margin = self.max_circumradius * (1.0 + 1e-9) + 1e-15

    # ---------------------------------------------------------------------------------
    # public queries
    # ---------------------------------------------------------------------------------

    def query(self, points: np.ndarray, return_face: bool = False
              ) -> tuple[np.ndarray, ...]:
        """Exact signed distance, closest points and directions for points (N, 3), m.

        Returns signed_distance (N,) m (negative inside), closest_points (N, 3) m on the
        surface, direction (N, 3): the unit vector from the query point toward its closest
        point. Where the distance is below 1e-12 m (a point on the surface) that vector is
        undefined and the inward unit pseudonormal (minus the outward one) of the closest
        feature is returned instead, i.e. the limit approached from outside. (On an edge
        or at a vertex, rounding decides whether that feature is the edge or vertex or an
        adjacent face; each of these normals points into the body.)
        With return_face=True also the index (N,) of the face holding the closest point.
        Any leading shape (..., 3) is accepted and kept in the outputs.
        """
        return self._run(points, return_face, exhaustive=False)

    def query_exhaustive(self, points: np.ndarray, return_face: bool = False
                         ) -> tuple[np.ndarray, ...]:
        """Same as `query` but testing every face for every point (O(F) per point)."""
        return self._run(points, return_face, exhaustive=True)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) exact signed distance, m, negative inside."""
        return self.query(points)[0]

    def closest_face(self, points: np.ndarray) -> np.ndarray:
        """(N,) index of the face that holds each point's closest surface point."""
        return self.query(points, return_face=True)[3]

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: strictly inside the mesh (signed distance < 0)."""
        return self.query(points)[0] < 0

    # ---------------------------------------------------------------------------------
    # implementation
    # ---------------------------------------------------------------------------------

    def _run(self, points: np.ndarray, return_face: bool, exhaustive: bool
             ) -> tuple[np.ndarray, ...]:
        points = np.asarray(points, dtype=np.float64)
        if points.shape[-1:] != (3,):
            raise ValueError(f"points must be (..., 3), got {points.shape}")
        lead = points.shape[:-1]
        flat = np.ascontiguousarray(points.reshape(-1, 3))
        if not np.all(np.isfinite(flat)):
            raise ValueError("points must be finite")
        n = len(flat)
        closest = np.empty((n, 3))
        normal = np.empty((n, 3))
        face = np.empty(n, dtype=np.int64)
        for start in range(0, n, self.chunk_size):
            sl = slice(start, min(start + self.chunk_size, n))
            search = self._search_all if exhaustive else self._search
            search(flat[sl], closest[sl], normal[sl], face[sl])
        offset = closest - flat
        distance = np.linalg.norm(offset, axis=1)
        # inside where (p - c) . n < 0; a point on the surface (== 0) counts as outside
        inside = np.einsum("ij,ij->i", offset, normal) > 0
        signed = np.where(inside, -distance, distance)
        on_surface = distance < 1e-12
        direction = np.divide(offset, distance[:, None], out=np.zeros_like(offset),
                              where=~on_surface[:, None])
        direction[on_surface] = -normal[on_surface]
        out: tuple[np.ndarray, ...] = (signed.reshape(lead), closest.reshape(*lead, 3),
                                       direction.reshape(*lead, 3))
        if return_face:
            out += (face.reshape(lead),)
        return out

    def _search(self, p: np.ndarray, closest: np.ndarray, normal: np.ndarray,
                face: np.ndarray) -> None:
        """Fill closest (n, 3), normal (n, 3) and face (n,) for one chunk of points (n, 3)."""
        n, k, tris = len(p), self._k, self._tris
        dk, ik = self._tree.query(p, k=k, workers=self.workers)
        dk, ik = dk.reshape(n, k), ik.reshape(n, k)
        idx = ik.ravel()
        cx, cy, cz, d2, region = _closest_on_triangles(
            np.repeat(p[:, 0], k), np.repeat(p[:, 1], k), np.repeat(p[:, 2], k),
            tris.data[:, idx])
        best = np.arange(n) * k + np.argmin(d2.reshape(n, k), axis=1)
        best_d2 = d2[best]
        best_tri = idx[best]
        closest[:] = np.stack([cx[best], cy[best], cz[best]], axis=1)
        normal[:] = tris.normals[best_tri, region[best]]
        face[:] = tris.parent[best_tri]
        self.stats.n_queries += n
        if k == len(tris):
            self.stats.n_certified += n  # every face was tested
            return
        failed = np.flatnonzero(np.sqrt(best_d2) > dk[:, -1] - self._margin)
        self.stats.n_certified += n - len(failed)
        self.stats.n_descended += len(failed)
        if len(failed):
            self._search_bvh(p, failed, best_d2, closest, normal, face)

    def _search_bvh(self, p: np.ndarray, rows: np.ndarray, best_d2: np.ndarray,
                    closest: np.ndarray, normal: np.ndarray, face: np.ndarray) -> None:
        """Exact search of the BVH for the points p[rows], improving on best_d2 (n,).

        best_d2 must be the squared distance to a face already found (an upper bound of
        the answer). A node is opened only if its bound is below it: no face in a node at
        least that far can be strictly closer. All points descend together, one level per
        step, as a flat list of (point, node) pairs; children replace their parent in
        place, so the list stays sorted by point. Arithmetic is in place to save
        temporaries (this loop is most of the query time).
        """
        px_all, py_all, pz_all = (np.ascontiguousarray(p[:, j]) for j in range(3))
        q = rows
        node = np.zeros(len(rows), dtype=np.int64)
        bound = best_d2[rows]
        for level, cyl in enumerate(self._nodes):
            if level:
                q = np.repeat(q, 2)
                bound = np.repeat(bound, 2)
                node = np.repeat(2 * node, 2)
                node[1::2] += 1
            nx, ny, nz, cx, cy, cz, lo_n, hi_n, radius = np.take(cyl, node, axis=1)
            dx = px_all[q] - cx
            dy = py_all[q] - cy
            dz = pz_all[q] - cz
            along = nx * dx
            along += ny * dy
            along += nz * dz
            # squared distance to the cylinder: axial gap^2 + radial gap^2
            across = dx * dx
            across += dy * dy
            across += dz * dz
            across -= along * along
            np.maximum(across, 0.0, out=across)
            np.sqrt(across, out=across)
            across -= radius
            np.maximum(across, 0.0, out=across)
            gap = np.maximum(lo_n - along, along - hi_n)
            np.maximum(gap, 0.0, out=gap)
            gap *= gap
            across *= across
            gap += across
            keep = gap < bound
            q, node, bound = q[keep], node[keep], bound[keep]
            if len(q) == 0:
                return
            grow = 2 if level + 1 < len(self._nodes) else self._leaf_width
            if len(q) * grow > self._max_pairs and len(rows) > 1:
                half = len(rows) // 2  # bound the memory: redo the halves separately
                self._search_bvh(p, rows[:half], best_d2, closest, normal, face)
                self._search_bvh(p, rows[half:], best_d2, closest, normal, face)
                return
        # leaves -> their faces (leaves hold leaf_width or leaf_width - 1 faces)
        tris = self._tris
        width = self._leaf_width
        tri = self._leaf_bounds[node][:, None] + np.arange(width)
        valid = tri < self._leaf_bounds[node + 1][:, None]
        q = np.repeat(q, width)[valid.ravel()]
        tri = tri[valid]
        px, py, pz = px_all[q], py_all[q], pz_all[q]
        # cheap per-face bound first: most faces of the surviving leaves are not closest
        # (the factor keeps rounding in the bound from pruning a face that ties)
        close = _disk_bound2(px, py, pz, tris.disk[:, tri]) < best_d2[q] * (1.0 + 1e-9)
        q, tri = q[close], tri[close]
        if len(q) == 0:
            return
        cx, cy, cz, d2, region = _closest_on_triangles(px[close], py[close], pz[close],
                                                       tris.data[:, tri])
        # per-point minimum over its run of candidates (q is sorted)
        new_run = np.r_[True, q[1:] != q[:-1]]
        run = np.cumsum(new_run) - 1
        run_min = np.minimum.reduceat(d2, np.flatnonzero(new_run))
        hits = np.flatnonzero(d2 == run_min[run])
        _, first = np.unique(run[hits], return_index=True)
        win = hits[first]
        target = q[win]
        better = d2[win] < best_d2[target]
        win, target = win[better], target[better]
        best_d2[target] = d2[win]
        closest[target] = np.stack([cx[win], cy[win], cz[win]], axis=1)
        normal[target] = tris.normals[tri[win], region[win]]
        face[target] = tris.parent[tri[win]]

    def _search_all(self, p: np.ndarray, closest: np.ndarray, normal: np.ndarray,
                    face: np.ndarray) -> None:
        """Test every (non-degenerate) face for every point p (n, 3); chunked over points."""
        tris = self._tris
        data = tris.data[:, None, :]  # (12, 1, T) broadcasts against (q, 1) points
        group = max(1, self._pair_budget // len(tris))
        for start in range(0, len(p), group):
            sl = slice(start, start + group)
            q = p[sl][:, :, None]  # (q, 3, 1)
            cx, cy, cz, d2, region = _closest_on_triangles(q[:, 0], q[:, 1], q[:, 2], data)
            j = np.argmin(d2, axis=1)
            r = np.arange(len(j))
            closest[sl] = np.stack([cx[r, j], cy[r, j], cz[r, j]], axis=1)
            normal[sl] = tris.normals[j, region[r, j]]
            face[sl] = tris.parent[j]


class NearSurfaces:
    """Fast closest surface points for points already near the surface, several meshes in
    one pass, each point on its own mesh.

    Tests only the k faces with the nearest centroids (one vectorised pass, no BVH
    descent, not certified exact as `MeshDistance.query` is), so it is meant for iterative
    solvers that keep points within a few mm of the surface, where the nearest face is
    among them; the answer is a point of the surface either way.

    The face centroids of all meshes go into one cKDTree with the mesh index as a fourth
    coordinate, scaled by `SEPARATION_M`: a point's k nearest centroids then all belong to
    its own mesh, so one tree query and one vectorised triangle pass serve any mix of
    meshes (the per-mesh loop's Python overhead was most of the refinement's cost).
    """

    SEPARATION_M = 1e3
    """Far beyond any mesh's extent (and any query's distance from it)."""

    def __init__(self, meshes: list[MeshDistance]) -> None:
        tris = [m._tris for m in meshes]
        self._data = np.ascontiguousarray(np.concatenate([t.data for t in tris], axis=1))
        self._normals = np.concatenate([m.face_normals[t.parent]
                                        for m, t in zip(meshes, tris)])
        centroid = np.concatenate(
            [np.column_stack([t.centroid, np.full(len(t), i * self.SEPARATION_M)])
             for i, t in enumerate(tris)])
        self._tree = cKDTree(centroid)
        self._min_faces = min(len(t) for t in tris)

    def closest_near(self, mesh_ids: np.ndarray, points: np.ndarray, k: int = 8
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Closest points (N, 3) on mesh `mesh_ids[i]` (N,) to points (N, 3), each in its
        mesh's frame, among the k faces with the nearest centroids, and those faces'
        outward normals (N, 3)."""
        points = np.atleast_2d(np.asarray(points, dtype=np.float64))
        mesh_ids = np.asarray(mesh_ids)
        k = int(min(k, self._min_faces))
        query = np.column_stack([points, mesh_ids * self.SEPARATION_M])
        _, idx = self._tree.query(query, k=k)
        idx = np.asarray(idx).reshape(len(points), k)
        cx, cy, cz, d2, _ = _closest_on_triangles(points[:, 0, None], points[:, 1, None],
                                                  points[:, 2, None], self._data[:, idx])
        best = np.argmin(d2, axis=1)
        rows = np.arange(len(points))
        closest = np.stack([cx[rows, best], cy[rows, best], cz[rows, best]], axis=1)
        return closest, self._normals[idx[rows, best]]
