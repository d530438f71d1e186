"""Where a single contact's force can act: the entry points of its line of action.

One contact force F at r on the robot shows at the base F/T as the wrench (F, r x F)
(`W_ext`'s channels BASE_F and BASE_T): the base wrench alone fixes F's line of action, and every
point of that line explains it. The joint torques tell links apart, but on one link,
or on links whose joints the line's moments cannot tell apart, each place where the
line enters the robot's surface with F pushing inward is a contact that explains the
wrench about equally well. A shell that is not convex (the bracelet's camera housing)
has several such places along one line; they can lie 5-10 cm apart.

`pushing_entries` finds them all, on every link: CDM's samples cover one of them at
times and miss the others, and the refinement (`Refinement(line_search=True)`) adds
them as candidates, so that the physics picks among all of them and the published
cloud keeps those it cannot tell apart. `rival_contacts` says, for a known contact,
which other places explain its wrench as well (the evaluation's identifiability flag).
Frames: base_link; units m, N.
"""

from __future__ import annotations

import numpy as np

from cdm_ros.constants import FRICTION_MU
from cdm_ros.qp.friction_cone import in_cone
from cdm_ros.robot.contact_wrench import BASE_F, BASE_T, wrench_matrices
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import RobotSurface

LINE_REACH_M = 1.4
"""Half-length of the line searched, from its point nearest the base origin (the arm
reaches about 1.1 m from it)."""
MIN_FORCE_N = 1.0
"""Below this base force the line of action is not resolved by the base moment."""
RIVAL_GAP_M = 0.02
"""`rival_contacts`: entries nearer than this to the contact are the contact itself."""
RIVAL_WHITENED = 3.0
"""`rival_contacts`: a wrench within this many noise standard deviations (whitened norm
of the 13 channels) of the contact's cannot be told from it in one window."""


def base_line(w_hat: np.ndarray, min_force_n: float = MIN_FORCE_N
              ) -> tuple[np.ndarray, np.ndarray] | None:
    """The line of action of a single contact's force from W_ext (13,): its point
    nearest the base origin (3,) m and its unit direction (3,) (the force's), base_link;
    None when the base force is under `min_force_n`.

    For a force F at r, the base moment is T = r x F, so F x T / |F|^2 is the foot of
    the perpendicular from the origin to the line."""
    w = np.asarray(w_hat, dtype=float)
    force, moment = w[BASE_F], w[BASE_T]
    norm2 = float(force @ force)
    if norm2 < min_force_n**2:
        return None
    return np.cross(force, moment) / norm2, force / np.sqrt(norm2)


def pushing_entries(surface: RobotSurface, pos: np.ndarray, rot: np.ndarray,
                    point: np.ndarray, direction: np.ndarray,
                    reach_m: float = LINE_REACH_M
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the line point + t direction (|t| <= reach_m, base_link) enters a link's
    touchable surface: the faces it crosses whose outward normal faces against
    `direction` (a force along it pushes there). Link ids (K,), points (K, 3) and outward
    unit normals (K, 3), base_link, on the surface; by link, then along the line. Link
    poses pos (7, 3), rot (7, 3, 3) from `Kinematics.link_poses()`."""
    links, points, normals = [], [], []
    origins = np.einsum("lji,lj->li", rot, point - pos)  # the line in each link's frame
    directions = np.einsum("lji,j->li", rot, direction)
    for link in np.flatnonzero(surface.boxes_on_segment(origins, directions, reach_m)):
        r, d_link = rot[link], directions[link]
        t, faces = surface.line_crossings(link, origins[link], d_link, reach_m)
        if len(t) == 0:
            continue
        n_link = surface.face_normals_link(link, faces)
        keep = (n_link @ d_link < 0) & surface.touchable[link][faces]
        links.extend([link] * int(keep.sum()))
        points.extend(point + t[keep, None] * direction)
        normals.extend(n_link[keep] @ r.T)
    if not links:
        return np.zeros(0, dtype=int), np.zeros((0, 3)), np.zeros((0, 3))
    return np.array(links, dtype=int), np.array(points), np.array(normals)


def rival_contacts(kin: Kinematics, surface: RobotSurface, link: int, point: np.ndarray,
                   force: np.ndarray, sigma: np.ndarray, mu: float = FRICTION_MU,
                   min_gap_m: float = RIVAL_GAP_M, max_whitened: float = RIVAL_WHITENED
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Other contacts that the same force explains as well as a given one: the entries
    of its line of action at least min_gap_m from `point`, with `force` inside their
    friction cone (`mu`, the QP's pyramid), whose wrench differs from the contact's by
    less than max_whitened in units of sigma (13,) (the noise of W_ext). On the same
    link the difference is exactly zero. kin at the contact's q; link, point (3,) m,
    force (3,) N, base_link. Returns their links (K,) and points (K, 3)."""
    pos, rot = kin.link_poses()
    norm = float(np.linalg.norm(force))
    links, points, normals = pushing_entries(surface, pos, rot, np.asarray(point, float),
                                             np.asarray(force, float) / norm)
    far = np.linalg.norm(points - point, axis=1) >= min_gap_m
    links, points, normals = links[far], points[far], normals[far]
    if len(links) == 0:
        return links, points
    inside = in_cone(np.broadcast_to(force, (len(links), 3)), -normals, mu)
    a = wrench_matrices(kin, np.concatenate([[link], links]),
                        np.concatenate([np.asarray(point, float)[None], points]))
    w = a @ np.asarray(force, float)  # (1 + K, 13)
    close = np.linalg.norm((w[1:] - w[0]) / sigma, axis=1) < max_whitened
    keep = inside & close
    return links[keep], points[keep]
