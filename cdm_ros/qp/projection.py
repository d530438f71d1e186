"""Candidate contacts onto the robot surface: nearest link, surface point, face normal.

CDM's samples are near, not on, the surface (paper, Exp. #2: 0.29 cm on average). The
QP needs a link (for J_i) and a normal (for the friction cone), so each candidate is
replaced by its closest point on the nearest link surface (exact mesh distance), whose
link it takes, with the outward normal of the face that holds that point. Frames:
base_link; distances in m.

`SurfaceProjector` gives exactly `RobotSurface.nearest_link`'s answer (a test holds
them equal) at a fraction of its cost: nearest_link runs the exact distance query of
all seven links for every point (~1-3 ms per link per call on the development
machine), while the nearest link is almost always one of one or two candidates. So a
link is queried for a point only if its bounding-box distance (a lower bound of the
distance to its surface) is within the smallest nearest-vertex distance over the links
(an upper bound of the distance to the nearest surface); the others cannot be nearest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from cdm_ros.robot.surface import RobotSurface

_SLACK_M = 1e-9
"""Added to the upper bound so rounding of the two bounds can never prune the nearest."""


@dataclass(slots=True)
class SurfaceContacts:
    """N candidate contacts on the surface, base_link.

    points: (N, 3) m on the link surfaces; links: (N,) link ids 0..6; normals: (N, 3)
    outward unit surface normals; distance: (N,) m from each raw candidate to its
    projected point (0 for contacts given on the surface).
    """

    points: np.ndarray
    links: np.ndarray
    normals: np.ndarray
    distance: np.ndarray

    def __len__(self) -> int:
        return len(self.points)

    def take(self, index: np.ndarray | list[int]) -> SurfaceContacts:
        """The contacts at `index` (a list or array of positions), as a new object."""
        index = np.asarray(index, dtype=int).reshape(-1)
        return SurfaceContacts(self.points[index], self.links[index], self.normals[index],
                               self.distance[index])


class SurfaceProjector:
    """Projects points onto the nearest link surface of a RobotSurface (module doc)."""

    def __init__(self, surface: RobotSurface) -> None:
        self.surface = surface
        verts = [m.vertices for m in surface.meshes]
        self._lo = np.array([v.min(axis=0) for v in verts])  # (7, 3) link-frame boxes
        self._hi = np.array([v.max(axis=0) for v in verts])
        self._trees = [cKDTree(v) for v in verts]

    def nearest(self, link_pos: np.ndarray, link_rot: np.ndarray, points_base: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Same as `RobotSurface.nearest_link`: link ids (N,), unsigned distances (N,) m
        and projected points (N, 3) base_link, for points (N, 3) base_link and link
        poses pos (7, 3), rot (7, 3, 3) in base_link."""
        p = np.asarray(points_base, dtype=float).reshape(-1, 3)
        n_links = len(self._trees)
        local = (p[None, :, :] - link_pos[:, None, :]) @ link_rot  # (7, N, 3): R^T (x - p)
        gap = np.maximum(np.maximum(self._lo[:, None] - local, local - self._hi[:, None]), 0)
        lower = np.sqrt(np.sum(gap * gap, axis=2))  # (7, N) box distance <= true distance
        upper = np.array([tree.query(x)[0] for tree, x in zip(self._trees, local)])
        need = lower <= upper.min(axis=0) + _SLACK_M
        dist = np.full((n_links, len(p)), np.inf)
        closest = np.zeros((n_links, len(p), 3))
        for link in range(n_links):
            rows = np.flatnonzero(need[link])
            if len(rows):
                d, c, _ = self.surface.signed_distance_link(link, local[link, rows])
                dist[link, rows], closest[link, rows] = np.abs(d), c
        links = np.argmin(dist, axis=0)
        cols = np.arange(len(p))
        c_local = closest[links, cols]
        projected = np.einsum("nij,nj->ni", link_rot[links], c_local) + link_pos[links]
        return links, dist[links, cols], projected

    def project(self, link_pos: np.ndarray, link_rot: np.ndarray, points_base: np.ndarray
                ) -> SurfaceContacts:
        """Points (N, 3) m, base_link, onto the nearest link surface, with normals."""
        links, distance, projected = self.nearest(link_pos, link_rot, points_base)
        p = np.asarray(points_base, dtype=float).reshape(-1, 3)
        return SurfaceContacts(projected, links.astype(int),
                               outward_normals(self.surface, link_pos, link_rot, links, p),
                               distance)


def outward_normals(surface: RobotSurface, link_pos: np.ndarray, link_rot: np.ndarray,
                    links: np.ndarray, points_base: np.ndarray) -> np.ndarray:
    """Outward unit normals (N, 3), base_link, of the faces of links (N,) closest to
    points (N, 3) base_link.

    Called with the raw candidates, not their projections: the face closest to a point
    is the face holding its projection, and asking with the raw point keeps the answer
    a deterministic function of the input where the projection lands on a mesh edge
    (a projected point there is on two faces, and rounding would pick either).
    """
    normals = np.zeros_like(points_base)
    for link in np.unique(links):
        sel = links == link
        local = (points_base[sel] - link_pos[link]) @ link_rot[link]
        normals[sel] = surface.outward_normal_link(int(link), local) @ link_rot[link].T
    return normals


def project_to_surface(surface: RobotSurface, link_pos: np.ndarray, link_rot: np.ndarray,
                       points_base: np.ndarray) -> SurfaceContacts:
    """Reference projection through `RobotSurface.nearest_link` (all seven links)."""
    points_base = np.asarray(points_base, dtype=float).reshape(-1, 3)
    links, distance, projected = surface.nearest_link(points_base, link_pos, link_rot)
    return SurfaceContacts(projected, links.astype(int),
                           outward_normals(surface, link_pos, link_rot, links, points_base),
                           distance)
