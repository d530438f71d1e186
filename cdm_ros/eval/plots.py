"""Figures: the robot's link surfaces at a configuration, with sample clouds on top.

Matplotlib with the Agg backend (no display needed); PNG output.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import robot_surface

LINK_COLOURS = plt.get_cmap("tab10")(np.arange(7))


def draw_robot(ax, q: np.ndarray, kin: Kinematics | None = None, alpha: float = 0.25,
               face_stride: int = 1) -> None:
    """Draw the seven link meshes at q (rad) into a 3D axis, in base_link (m)."""
    kin = kin or Kinematics()
    kin.update(np.asarray(q, dtype=float))
    pos, rot = kin.link_poses()
    for link, mesh in enumerate(robot_surface().meshes):
        tri = mesh.vertices[mesh.faces[::face_stride]] @ rot[link].T + pos[link]
        ax.add_collection3d(Poly3DCollection(tri, facecolor=LINK_COLOURS[link], alpha=alpha,
                                             edgecolor="none"))
    _equal_axes(ax, pos)


def draw_points(ax, points_base: np.ndarray, colour: str, label: str, size: float = 8.0,
                marker: str = "o") -> None:
    p = np.atleast_2d(points_base)
    ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=size, c=colour, label=label, marker=marker,
               depthshade=False)


def _equal_axes(ax, centre_points: np.ndarray, half_width: float | None = None) -> None:
    lo, hi = centre_points.min(0) - 0.15, centre_points.max(0) + 0.15
    mid, half = (lo + hi) / 2, half_width or (hi - lo).max() / 2
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(max(mid[2] - half, -0.05), mid[2] + half)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
