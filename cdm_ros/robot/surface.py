"""The touchable surface of the seven links: area-uniform sampling and exact distance.

Link meshes are the outer shells derived from Kinova's CAD meshes
(`description/meshes/<link>.obj`, `cdm_ros.robot.shells`), in their link frames. Where a
neighbouring link covers a shell at a joint (`description/touchable.npz`, made by
`cdm generate-robot`), its faces are excluded from sampling (a contact cannot happen
there), but they are part of the link's closed surface for distances.

Frames: `*_link` arrays are in the link's own frame, `*_base` arrays in base_link.
Link poses come from `Kinematics.link_poses()`: positions (7, 3), rotations (7, 3, 3).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree

from cdm_ros.robot.loaders import DESCRIPTION_DIR, LINK_NAMES
from cdm_ros.robot.mesh_distance import MeshDistance, NearSurfaces
from cdm_ros.robot.mesh_geometry import face_areas, face_normals, load_obj, point_in_triangles
from cdm_ros.robot.vec import cross

TOUCHABLE_FILE = DESCRIPTION_DIR / "touchable.npz"


def touchable_masks() -> list[np.ndarray]:
    """(F_l,) bool per link, link order: the shell faces no neighbour covers."""
    with np.load(TOUCHABLE_FILE) as data:
        return [np.asarray(data[name], dtype=bool) for name in LINK_NAMES]


class RobotSurface:
    """Sampling and exact signed distance for the seven link surfaces."""

    def __init__(self) -> None:
        self.meshes = [load_obj(DESCRIPTION_DIR / "meshes" / f"{n}.obj") for n in LINK_NAMES]
        self.touchable = touchable_masks()
        for name, mesh, mask in zip(LINK_NAMES, self.meshes, self.touchable):
            if len(mask) != mesh.n_faces:
                raise ValueError(f"{TOUCHABLE_FILE}: {name} has {len(mask)} entries for "
                                 f"{mesh.n_faces} faces (run `cdm generate-robot`)")
        self.areas = np.array([face_areas(m)[t].sum() for m, t in zip(self.meshes, self.touchable)])
        self._distance = [MeshDistance(m) for m in self.meshes]
        self._near = NearSurfaces(self._distance)
        self._normals = [face_normals(m) for m in self.meshes]
        # For pruning `nearest_link`: link-frame bounding boxes and vertex trees.
        self._box_lo = np.array([m.vertices.min(axis=0) for m in self.meshes])
        self._box_hi = np.array([m.vertices.max(axis=0) for m in self.meshes])
        self._vertex_trees = [cKDTree(m.vertices) for m in self.meshes]
        self._centroid_trees = [cKDTree(m.vertices[m.faces].mean(axis=1)) for m in self.meshes]
        # For `line_crossings`: each link's largest centroid-to-vertex distance.
        self._face_reach = [float(np.linalg.norm(m.vertices[m.faces]
                                                 - m.vertices[m.faces].mean(1, keepdims=True),
                                                 axis=2).max()) for m in self.meshes]
        # Sampling runs per scenario: keep each link's face distribution ready.
        self._face_cdf = []
        for m, t in zip(self.meshes, self.touchable):
            w = np.where(t, face_areas(m), 0.0)
            self._face_cdf.append(np.cumsum(w) / w.sum())

    @property
    def n_links(self) -> int:
        return len(self.meshes)

    def sample(self, n: int, rng: np.random.Generator, link_ids: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Area-uniform points on the touchable surface.

        link_ids: None draws the link of each point with probability proportional to
        its touchable area (uniform over the whole robot); an (n,) array fixes them.
        Returns link ids (n,), points (n, 3) and outward unit normals (n, 3), link frames.
        """
        if link_ids is None:
            link_ids = rng.choice(self.n_links, size=n, p=self.areas / self.areas.sum())
        link_ids = np.asarray(link_ids, dtype=int)
        points, normals = np.zeros((n, 3)), np.zeros((n, 3))
        for link in np.unique(link_ids):
            sel = np.flatnonzero(link_ids == link)
            face = np.searchsorted(self._face_cdf[link], rng.random(len(sel)), side="right")
            face = np.minimum(face, len(self._face_cdf[link]) - 1)
            mesh = self.meshes[link]
            points[sel] = point_in_triangles(mesh.vertices[mesh.faces[face]], rng)
            normals[sel] = self._normals[link][face]
        return link_ids, points, normals

    def is_touchable(self, link: int, points_link: np.ndarray) -> np.ndarray:
        """(N,) bool for points on (or within a face size of) link `link`'s shell, link
        frame: the face with the nearest centre is touchable. Cheap (a k-d tree query);
        for points already projected onto the surface."""
        _, face = self._centroid_trees[link].query(np.asarray(points_link, dtype=float))
        return self.touchable[link][face]

    def is_smooth(self, link: int, points_link: np.ndarray, radius_m: float = 3e-3,
                  max_angle_deg: float = 30.0) -> np.ndarray:
        """(N,) bool: the shell is smooth around each point (on link `link`, link frame):
        every face whose centre lies within radius_m has its normal within max_angle_deg
        of the normal of the face nearest the point. False near the shells' sharp edges
        and thin rims (Kinova's caps and sockets), where a few mm decide the normal."""
        points_link = np.atleast_2d(np.asarray(points_link, dtype=float))
        tree, normals = self._centroid_trees[link], self._normals[link]
        _, own = tree.query(points_link)
        cos_max = np.cos(np.radians(max_angle_deg))
        out = np.empty(len(points_link), dtype=bool)
        for i, near in enumerate(tree.query_ball_point(points_link, radius_m)):
            out[i] = bool(np.all(normals[near] @ normals[own[i]] >= cos_max))
        return out

    def signed_distance_link(self, link: int, points_link: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact signed distance (N,) to link `link`, closest points (N, 3) and unit
        directions toward them (N, 3), all in that link's frame."""
        return self._distance[link].query(np.asarray(points_link, dtype=float))

    def box_gap_link(self, link: int, points_link: np.ndarray) -> np.ndarray:
        """(N,) distance, m, of points (N, 3) in link `link`'s frame to that link's
        bounding box (0 inside it): a cheap lower bound of the distance to the link's
        surface, and a point with a positive gap is outside the link."""
        local = np.atleast_2d(np.asarray(points_link, dtype=float))
        gap = np.maximum(np.maximum(self._box_lo[link] - local, local - self._box_hi[link]),
                         0.0)
        return np.sqrt(np.sum(gap * gap, axis=1))

    def signed_distance_base(self, points_base: np.ndarray, pos: np.ndarray, rot: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Signed distance of points (N, 3) to every link: (N, 7), with closest points
        (N, 7, 3) and unit directions toward them (N, 7, 3), in base_link."""
        points_base = np.atleast_2d(points_base)
        n = len(points_base)
        dist = np.zeros((n, self.n_links))
        closest = np.zeros((n, self.n_links, 3))
        direction = np.zeros((n, self.n_links, 3))
        for link in range(self.n_links):
            local = (points_base - pos[link]) @ rot[link]  # R^T (x - p), row-wise
            d, c, g = self.signed_distance_link(link, local)
            dist[:, link] = d
            closest[:, link] = c @ rot[link].T + pos[link]
            direction[:, link] = g @ rot[link].T
        return dist, closest, direction

    def nearest_link(self, points_base: np.ndarray, pos: np.ndarray, rot: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Project points (N, 3) onto the nearest link surface (exact).

        Returns link ids (N,), unsigned distances (N,) m, projected points (N, 3) base.
        A link's exact distance query (the costly part) runs for a point only when the
        link's bounding box is no farther than the nearest mesh vertex of any link: the
        box distance bounds the surface distance from below, the nearest vertex from
        above, so the links skipped cannot be the nearest.
        """
        p = np.asarray(points_base, dtype=float).reshape(-1, 3)
        local = (p[None, :, :] - pos[:, None, :]) @ rot  # (7, N, 3): R^T (x - p_link)
        gap = np.maximum(np.maximum(self._box_lo[:, None] - local,
                                    local - self._box_hi[:, None]), 0.0)
        lower = np.sqrt(np.sum(gap * gap, axis=2))  # (7, N)
        upper = np.array([tree.query(x)[0] for tree, x in zip(self._vertex_trees, local)])
        need = lower <= upper.min(axis=0) + 1e-9  # slack: rounding never prunes the nearest
        dist = np.full((self.n_links, len(p)), np.inf)
        closest = np.zeros((self.n_links, len(p), 3))
        for link in range(self.n_links):
            rows = np.flatnonzero(need[link])
            if len(rows):
                d, c, _ = self.signed_distance_link(link, local[link, rows])
                dist[link, rows], closest[link, rows] = np.abs(d), c
        links = np.argmin(dist, axis=0)
        cols = np.arange(len(p))
        projected = np.einsum("nij,nj->ni", rot[links], closest[links, cols]) + pos[links]
        return links, dist[links, cols], projected

    def closest_near_link(self, link_ids: np.ndarray, points_link: np.ndarray, k: int = 8
                          ) -> tuple[np.ndarray, np.ndarray]:
        """Points (N, 3) already within a few mm of link `link_ids[i]` (N,), each in its
        link's frame, onto that link: closest surface points and outward face normals
        (N, 3), link frames. Fast, not certified exact (tests the k faces with the nearest
        centroids; `NearSurfaces`): for iterative solvers that stay near the surface."""
        return self._near.closest_near(link_ids, points_link, k)

    def closest_near_base(self, link_ids: np.ndarray, points_base: np.ndarray, pos: np.ndarray,
                          rot: np.ndarray, k: int = 8) -> tuple[np.ndarray, np.ndarray]:
        """`closest_near_link` for points (N, 3) in base_link at link poses pos (7, 3),
        rot (7, 3, 3): closest points and outward normals (N, 3), base_link."""
        links = np.asarray(link_ids, dtype=int)
        local = to_link(links, points_base, pos, rot)
        closest, normal = self._near.closest_near(links, local, k)
        return to_base(links, closest, pos, rot), to_base(links, normal, pos, rot, points=False)

    def boxes_on_segment(self, origins_link: np.ndarray, directions_link: np.ndarray,
                         half_length_m: float) -> np.ndarray:
        """(7,) bool: the segment origin + t d, |t| <= half_length_m, given in each link's
        frame (origins, directions (7, 3)), meets that link's bounding box."""
        t_in, t_out = _slab_interval(self._box_lo, self._box_hi, origins_link,
                                     directions_link, half_length_m)
        return t_in <= t_out

    def line_crossings(self, link: int, origin_link: np.ndarray, direction_link: np.ndarray,
                       half_length_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Where the segment origin + t d, |t| <= half_length_m (d unit, link frame),
        crosses link `link`'s shell: t (K,) m, ascending, and the face crossed (K,).
        Exact (Moller-Trumbore) on the faces whose centroids lie near the segment, found
        by k-d tree queries at points along it; an empty result when the segment misses
        the link's bounding box."""
        o, d = np.asarray(origin_link, float), np.asarray(direction_link, float)
        t_in, t_out = (float(t) for t in _slab_interval(self._box_lo[link],
                                                         self._box_hi[link], o, d,
                                                         half_length_m))
        none = np.zeros(0), np.zeros(0, dtype=int)
        if not t_in <= t_out:
            return none
        reach = self._face_reach[link]
        ts = np.arange(t_in, t_out + reach, reach)
        near = self._centroid_trees[link].query_ball_point(o + ts[:, None] * d, 1.5 * reach)
        faces = np.unique(np.fromiter((f for row in near for f in row), dtype=int))
        if len(faces) == 0:
            return none
        tri = self.meshes[link].vertices[self.meshes[link].faces[faces]]  # (F, 3, 3)
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        p = cross(d, e2)
        det = np.einsum("fi,fi->f", e1, p)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - tri[:, 0]
        u = np.einsum("fi,fi->f", s, p) * inv
        qv = cross(s, e1)
        v = (qv @ d) * inv
        t = np.einsum("fi,fi->f", e2, qv) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (np.abs(t) <= half_length_m)
        order = np.argsort(t[hit])
        return t[hit][order], faces[hit][order]

    def nearby_normals_base(self, link_ids: np.ndarray, points_base: np.ndarray,
                            pos: np.ndarray, rot: np.ndarray, k: int,
                            radius_m: float) -> np.ndarray:
        """(N, k, 3) outward unit normals, base_link, of the k faces whose centres are
        nearest each point (N, 3) base_link on link link_ids (N,): the normals a contact
        there may have (at an edge of the shell, the faces on both sides). A face whose
        centre is farther than radius_m is replaced by the nearest face's normal."""
        links = np.asarray(link_ids, dtype=int)
        points = np.atleast_2d(np.asarray(points_base, dtype=float))
        out = np.empty((len(points), k, 3))
        for link in np.unique(links):
            rows = np.flatnonzero(links == link)
            local = (points[rows] - pos[link]) @ rot[link]
            dist, faces = self._centroid_trees[link].query(local, k)
            faces = np.where(dist <= radius_m, faces, faces[:, :1])
            out[rows] = self._normals[link][faces] @ rot[link].T
        return out

    def face_normals_link(self, link: int, faces: np.ndarray) -> np.ndarray:
        """Outward unit normals (K, 3) of faces (K,) of link `link`, its frame."""
        return self._normals[link][faces]

    def outward_normal_link(self, link: int, points_link: np.ndarray) -> np.ndarray:
        """Outward unit normals (N, 3) of the faces closest to points on link `link`."""
        face = self._distance[link].closest_face(np.asarray(points_link, dtype=float))
        return self._normals[link][face]


def _slab_interval(box_lo: np.ndarray, box_hi: np.ndarray, origin: np.ndarray,
                   direction: np.ndarray, half_length_m: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The t interval (t_in, t_out) in which origin + t direction, |t| <= half_length_m,
    is inside the box [box_lo, box_hi] (over the last axis; empty when t_in > t_out):
    the slab test, for boxes (..., 3) and segments (..., 3) that broadcast."""
    with np.errstate(divide="ignore", invalid="ignore"):  # direction may have zeros
        t1, t2 = (box_lo - origin) / direction, (box_hi - origin) / direction
    t_in = np.maximum(np.nanmax(np.minimum(t1, t2), axis=-1), -half_length_m)
    t_out = np.minimum(np.nanmin(np.maximum(t1, t2), axis=-1), half_length_m)
    return t_in, t_out


@lru_cache(maxsize=1)
def robot_surface() -> RobotSurface:
    """The shared RobotSurface (building the distance structures takes a moment)."""
    return RobotSurface()


def to_base(link_ids: np.ndarray, vectors_link: np.ndarray, pos: np.ndarray, rot: np.ndarray,
            points: bool = True) -> np.ndarray:
    """Express per-link points (or, with points=False, directions) in base_link."""
    out = np.einsum("nij,nj->ni", rot[link_ids], vectors_link)
    return out + pos[link_ids] if points else out


def to_link(link_ids: np.ndarray, points_base: np.ndarray, pos: np.ndarray,
            rot: np.ndarray) -> np.ndarray:
    """Points (N, 3) in base_link, each in the frame of its link `link_ids` (N,): the
    inverse of `to_base`."""
    return np.einsum("nji,nj->ni", rot[link_ids],
                     np.asarray(points_base, float) - pos[link_ids])
