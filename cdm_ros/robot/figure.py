"""A picture of the robot surface: every link shell at a configuration, touchable faces
coloured per link, covered faces grey (`cdm generate-robot --figure PNG`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

LINK_COLOURS = ("#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1")
COVERED_COLOUR = "#9a9a9a"
FIGURE_Q = np.array([0.0, 0.6, 0.0, 1.9, 0.0, 0.9, 0.0])
"""Joint angles (rad) of the figure: elbow and wrist bent, so every link is seen."""


def add_link_shells(ax, q: np.ndarray, alpha: float = 1.0) -> np.ndarray:
    """Draw the seven link shells at q (rad) into a 3D axes, base_link frame: touchable
    faces in their link's colour, covered ones grey, shaded by a fixed light; returns the
    link origins (7, 3) m."""
    import matplotlib
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from cdm_ros.robot.kinematics import Kinematics
    from cdm_ros.robot.surface import robot_surface

    surface = robot_surface()
    kin = Kinematics()
    kin.update(np.asarray(q, dtype=float))
    pos, rot = kin.link_poses()
    light = np.array([0.4, -0.5, 0.75]) / np.linalg.norm([0.4, -0.5, 0.75])
    covered = np.array(matplotlib.colors.to_rgb(COVERED_COLOUR))[None]
    for link, (mesh, touchable) in enumerate(zip(surface.meshes, surface.touchable,
                                                 strict=True)):
        tri = mesh.vertices[mesh.faces] @ rot[link].T + pos[link]  # (F, 3, 3) base_link
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-18)
        shade = 0.45 + 0.55 * np.clip(normal @ light, 0.0, 1.0)
        base = np.where(touchable[:, None],
                        np.array(matplotlib.colors.to_rgb(LINK_COLOURS[link]))[None], covered)
        ax.add_collection3d(Poly3DCollection(tri, facecolors=base * shade[:, None],
                                             edgecolor="none", alpha=alpha))
    return np.asarray(pos)


def set_cube_limits(ax, points: np.ndarray, margin_m: float = 0.15) -> None:
    """Equal-aspect limits around points (N, 3) m, never below the mounting plane."""
    lo, hi = points.min(axis=0) - margin_m, points.max(axis=0) + margin_m
    span, centre = (hi - lo).max(), (hi + lo) / 2
    ax.set_xlim(centre[0] - span / 2, centre[0] + span / 2)
    ax.set_ylim(centre[1] - span / 2, centre[1] + span / 2)
    z0 = max(0.0, centre[2] - span / 2)
    ax.set_zlim(z0, z0 + span)
    ax.set_box_aspect((1, 1, 1))


def draw_links(path: str | Path, q: np.ndarray = FIGURE_Q) -> Path:
    """Render the seven link shells at `q` (base_link frame) into a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(8, 8))
    ax = fig.add_subplot(projection="3d")
    set_cube_limits(ax, add_link_shells(ax, q))
    ax.view_init(elev=20, azim=-60)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title("Gen3 link shells from Kinova's meshes (grey: covered by a neighbour)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def draw_sections(path: str | Path, description_dir: Path | None = None,
                  resolution: int = 160) -> Path:
    """Cross-sections (plane x = 0 of each link frame) of every derived shell (grey:
    inside) with Kinova's CAD surface drawn over it (red: within 0.4 mm of its
    triangles, inner walls and cavities included), into a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cdm_ros.robot.loaders import (
        DESCRIPTION_DIR,
        KINOVA_STL,
        KINOVA_SUBDIR,
        MESH_SUBDIR,
    )
    from cdm_ros.robot.mesh_distance import MeshDistance
    from cdm_ros.robot.mesh_geometry import load_obj
    from cdm_ros.robot.shells import load_stl

    folder = Path(description_dir) if description_dir is not None else DESCRIPTION_DIR
    fig, axes = plt.subplots(2, 4, figsize=(16, 8.5))
    for ax, (body, stl) in zip(axes.ravel(), KINOVA_STL.items()):
        shell = load_obj(folder / MESH_SUBDIR / f"{body}.obj")
        cad = load_stl(folder / KINOVA_SUBDIR / stl)
        lo, hi = shell.vertices.min(axis=0) - 0.004, shell.vertices.max(axis=0) + 0.004
        y, z = np.meshgrid(np.linspace(lo[1], hi[1], resolution),
                           np.linspace(lo[2], hi[2], resolution))
        plane = np.stack([np.zeros(y.size), y.ravel(), z.ravel()], axis=1)
        inside = MeshDistance(shell).signed_distance(plane).reshape(y.shape) < 0
        near_cad = np.abs(MeshDistance(cad, require_watertight=False).query(plane)[0])
        ax.contourf(y * 100, z * 100, inside, levels=[0.5, 1.5], colors=["0.75"])
        ax.contour(y * 100, z * 100, near_cad.reshape(y.shape), levels=[4e-4],
                   colors="r", linewidths=0.6)
        ax.set_aspect("equal")
        ax.set_title(body, fontsize=10)
        ax.set_xlabel("y (cm)")
        ax.set_ylabel("z (cm)")
    fig.suptitle("Derived shells (grey, the plane x = 0 of each link frame) and Kinova's "
                 "CAD surface (red), inner walls included")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
