"""Candidate contacts onto the robot surface: nearest link, surface point, face normal.

CDM's samples are near, not on, the surface (paper, Exp. #2: 0.29 cm on average). The
QP needs a link (for J_i) and a normal (for the friction cone), so each candidate is
replaced by its closest point on the nearest link surface (exact mesh distance), whose
link it takes, with the outward normal of the face that holds that point. Frames:
base_link; distances in m.

The nearest link comes from `RobotSurface.nearest_link` (exact, pruned to the links
that can be nearest); this module adds the face normals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdm_ros.robot.surface import RobotSurface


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
    """Projects points onto the nearest link surface of a RobotSurface, with normals."""

    def __init__(self, surface: RobotSurface) -> None:
        self.surface = surface

    def project(self, link_pos: np.ndarray, link_rot: np.ndarray, points_base: np.ndarray
                ) -> SurfaceContacts:
        """Points (N, 3) m, base_link, onto the nearest link surface, with normals."""
        p = np.asarray(points_base, dtype=float).reshape(-1, 3)
        links, distance, projected = self.surface.nearest_link(p, link_pos, link_rot)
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
