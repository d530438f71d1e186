"""Contacts remembered from history (`Anchor`): a point that rides with its link, its
force and that force's uncertainty, and the tests of whether a new estimate is the same
contact (`away_from_last`, `force_jump`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from cdm_ros.inference.surface_refiner import SurfaceRefiner
from cdm_ros.robot.kinematics import Kinematics

SAME_CONTACT_M = 0.02
"""Candidates within this of the tracked contacts are the same contacts."""
FORCE_SIGMA_FLOOR_N = 0.1
"""Smallest standard deviation (N) of a remembered force: below the sensors' resolution
a force is not known better however long it was seen."""
FORCE_JUMP_SIGMAS = 5.0
"""A force change beyond this many standard deviations is not the same contact's."""


@dataclass(frozen=True)
class Anchor:
    """A contact remembered from history: its point in its link's frame (it moves with
    the link) and, when known, its force (base_link, N) and how old that is."""

    link: int
    point_link: np.ndarray
    """(3,) m, link frame."""
    force_base: np.ndarray | None = None
    """(3,) N, base_link: the force estimated with the point, or None."""
    force_sigma_n: float = 0.0
    """N, per-component std of that estimate when it was made (sensor noise)."""
    age_s: float = 0.0
    """Seconds since the point and force were estimated."""

    @classmethod
    def from_base(cls, kin: Kinematics, link: int, point_base: np.ndarray,
                  force_base: np.ndarray | None = None, force_sigma_n: float = 0.0
                  ) -> Anchor:
        """From a point (3,) in base_link at the kinematics' current q (and its force
        (3,) N, base_link, with its std)."""
        pos, rot = kin.link_poses()
        force = None if force_base is None else np.asarray(force_base, float).copy()
        return cls(int(link), rot[link].T @ (np.asarray(point_base, float) - pos[link]),
                   force, float(force_sigma_n))

    def aged(self, dt_s: float) -> Anchor:
        return replace(self, age_s=self.age_s + dt_s)

    def force_std_n(self, rate_n_per_s: float) -> float:
        """The remembered force's std (N, per component) now: its estimate's, grown by
        rate_n_per_s per second of age, never below FORCE_SIGMA_FLOOR_N."""
        return float(np.sqrt(max(self.force_sigma_n, FORCE_SIGMA_FLOOR_N) ** 2
                             + (rate_n_per_s * self.age_s) ** 2))

    def on_surface(self, kin: Kinematics, refiner: SurfaceRefiner
                   ) -> tuple[np.ndarray, np.ndarray]:
        """The point (3,) and its outward normal (3,), base_link, at the current q."""
        pos, rot = kin.link_poses()
        point = rot[self.link] @ self.point_link + pos[self.link]
        p, n = refiner.project(np.array([self.link]), point[None], pos, rot)
        return p[0], n[0]


NO_FORCE = Anchor(-1, np.zeros(3))  # a placeholder contact without a prior


def away_from_last(points: np.ndarray) -> np.ndarray:
    """(m,) bool: candidate i's contacts (m, n_c, 3) are not those of the last candidate
    (some contact farther than SAME_CONTACT_M from its counterpart, in the pairing of
    the contacts that fits best)."""
    last = points[-1]
    if points.shape[1] == 1:
        return np.linalg.norm(points[:, 0] - last[0], axis=1) > SAME_CONTACT_M
    straight = np.linalg.norm(points - last, axis=2).max(1)
    swapped = np.linalg.norm(points - last[::-1], axis=2).max(1)
    return np.minimum(straight, swapped) > SAME_CONTACT_M


def force_jump(old: Anchor, new: Anchor, rate_n_per_s: float | None) -> bool:
    """new's force differs from old's by more than FORCE_JUMP_SIGMAS standard deviations
    (old's grown with its age at the prior's rate); False without forces or a rate."""
    if rate_n_per_s is None or old.force_base is None or new.force_base is None:
        return False
    sigma = np.hypot(old.force_std_n(rate_n_per_s),
                     max(new.force_sigma_n, FORCE_SIGMA_FLOOR_N))
    return bool(np.linalg.norm(new.force_base - old.force_base) > FORCE_JUMP_SIGMAS * sigma)
