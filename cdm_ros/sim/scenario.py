"""Random contact scenarios, per the paper's dataset section.

A scenario is a configuration q0 and one or two point contacts:
- q0 uniform within the joint sampling limits, rejected when non-adjacent links collide
  (MuJoCo convex hulls, conservative), when any part of the arm is below the mounting
  plane z = 0 (a table-mounted arm), or when a joint is within JOINT_STOP_MARGIN_RAD of
  its mechanical stop;
- contact 1 at step 0 (or, with probability onset_fraction, at a step uniform in
  1..ONSET_MAX_STEP, so that the trajectory holds windows in which the contact begins);
  with probability 1 - single_fraction a contact 2 at step 150 on another link (at most
  one contact per link);
- points area-uniform over the touchable surface of the seven links (the link is drawn
  in proportion to its area), rejected when inside (or within 1 mm of) another link;
- force inside the friction cone (mu = FRICTION_MU) around the inward normal, direction
  uniform over the cone's solid angle, magnitude uniform in FORCE_MAGNITUDE_RANGE_N,
  held constant in base_link once applied (a step: no ramp).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from cdm_ros.constants import (
    FORCE_MAGNITUDE_RANGE_N,
    FRICTION_MU,
    SECOND_CONTACT_STEP,
    WINDOW_STEPS,
)
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.loaders import joint_has_stop, joint_sampling_limits, load_mujoco
from cdm_ros.robot.surface import robot_surface, to_base
from cdm_ros.robot.vec import cross

SINGLE_FRACTION = 0.2
"""Fraction of trajectories that stay single-contact for their whole 300 ms."""
CLEARANCE_M = 1e-3
"""A contact point must be at least this far outside every other link."""
TABLE_Z = 0.0
"""Mounting plane height (m) in base_link: no link may go below it."""
JOINT_STOP_MARGIN_RAD = 0.05
"""q0 keeps every joint this far from its mechanical stops. A push deflects a joint by a
few 0.01 rad (test_sim: < 0.05 with the transients); nearer, a contact can press the
joint into its stop, whose reaction torque no sensor measures and the DOB reads as
part of the external torque, one no contact explains (held-out seed 1001, trajectory
166: joint 4 at its stop, 3.5 N m of a 21 N push on link 6 taken by the stop, 36 sigma
of that joint's residual at the true contact). A real Gen3's controller keeps the joints
off their stops, so a scenario there is not one the estimators must face. Rejection,
not a narrower range: every draw clear of the stops is the draw it was without the
margin, so only the trajectories whose first valid draw was near a stop change."""
ONSET_MAX_STEP = WINDOW_STEPS
"""Latest start of a delayed contact 1 (steps): within the first window's span."""


@dataclass(frozen=True)
class ContactSpec:
    """One applied contact. Point and normal in the link's frame, force in base_link."""

    link: int
    point_link: np.ndarray
    normal_link: np.ndarray
    force_base: np.ndarray
    start_step: int


@dataclass(frozen=True)
class Scenario:
    q0: np.ndarray
    contacts: tuple[ContactSpec, ...]

    def contacts_base(self, kin: Kinematics
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The contacts at q0 in base_link: links (n,), points (n, 3) m, outward normals
        (n, 3), forces (n, 3) N. Updates `kin` to q0."""
        kin.update(self.q0)
        pos, rot = kin.link_poses()
        links = np.array([c.link for c in self.contacts])
        points = to_base(links, np.array([c.point_link for c in self.contacts]), pos, rot)
        normals = to_base(links, np.array([c.normal_link for c in self.contacts]), pos, rot,
                          points=False)
        forces = np.array([c.force_base for c in self.contacts])
        return links, points, normals, forces


def friction_cone_direction(inward: np.ndarray, mu: float, rng: np.random.Generator
                            ) -> np.ndarray:
    """Unit vector uniform over the solid angle of the cone of half-angle atan(mu)."""
    cos_max = 1.0 / np.sqrt(1.0 + mu * mu)
    cos_t = rng.uniform(cos_max, 1.0)
    sin_t = np.sqrt(1.0 - cos_t**2)
    phi = rng.uniform(0.0, 2 * np.pi)
    t1 = cross(inward, [1.0, 0.0, 0.0] if abs(inward[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = cross(inward, t1)
    return cos_t * inward + sin_t * (np.cos(phi) * t1 + np.sin(phi) * t2)


class ScenarioSampler:
    """Draws valid scenarios; deterministic for a given rng state."""

    def __init__(self, single_fraction: float = SINGLE_FRACTION, mu: float = FRICTION_MU,
                 onset_fraction: float = 0.0,
                 stop_margin_rad: float = JOINT_STOP_MARGIN_RAD) -> None:
        if not 0.0 <= onset_fraction <= 1.0:
            raise ValueError(f"onset_fraction must be in [0, 1], got {onset_fraction}")
        self.single_fraction, self.mu = single_fraction, mu
        self.onset_fraction = onset_fraction
        self.surface = robot_surface()
        self.kin = Kinematics()
        self._collision_model = load_mujoco(contacts=True)
        self._collision_data = mujoco.MjData(self._collision_model)
        # A fixed subset of vertices per link is enough to check the mounting plane.
        self._probe_points = [m.vertices[::7] for m in self.surface.meshes]
        self.limits = joint_sampling_limits()
        self.stop_margin_rad = stop_margin_rad
        self._has_stop = joint_has_stop()

    def _clear_of_stops(self, q: np.ndarray) -> bool:
        """Whether every joint with a stop is at least stop_margin_rad from it."""
        gap = np.minimum(q - self.limits[:, 0], self.limits[:, 1] - q)
        return bool(np.all(gap[self._has_stop] >= self.stop_margin_rad))

    def _valid_configuration(self, q: np.ndarray) -> bool:
        if not self._clear_of_stops(q):
            return False
        model, data = self._collision_model, self._collision_data
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        if data.ncon > 0:
            return False
        self.kin.update(q)
        pos, rot = self.kin.link_poses()
        lowest = min(float((pts @ r.T + p)[:, 2].min())
                     for pts, p, r in zip(self._probe_points, pos, rot))
        return lowest >= TABLE_Z

    def sample_configuration(self, rng: np.random.Generator) -> np.ndarray:
        while True:
            q = rng.uniform(self.limits[:, 0], self.limits[:, 1])
            if self._valid_configuration(q):
                return q

    def _clear_of(self, link: int, point_base: np.ndarray, pos: np.ndarray, rot: np.ndarray
                  ) -> bool:
        """Whether a point (1, 3) in base_link is more than CLEARANCE_M outside link `link`
        at link poses pos (7, 3) m, rot (7, 3, 3)."""
        local = (point_base - pos[link]) @ rot[link]
        # Far outside the link's bounding box is far outside the link: the exact distance
        # (a BVH descent, most of the sampler's time) is needed only for the points near it.
        if self.surface.box_gap_link(link, local)[0] > CLEARANCE_M:
            return True
        return bool(self.surface.signed_distance_link(link, local)[0][0] > CLEARANCE_M)

    def _sample_contact(self, rng: np.random.Generator, pos: np.ndarray, rot: np.ndarray,
                        exclude_links: set[int], start_step: int) -> ContactSpec:
        while True:
            link, point, normal = (a[0] for a in self.surface.sample(1, rng))
            link = int(link)
            if link in exclude_links:
                continue
            point_base = to_base(np.array([link]), point[None], pos, rot)
            # Only the neighbours can reach into a link: the configuration check keeps
            # the other links apart (their convex hulls do not touch).
            if all(self._clear_of(other, point_base, pos, rot) for other in (link - 1, link + 1)
                   if 0 <= other < self.surface.n_links):
                break
        inward_base = -(rot[link] @ normal)
        direction = friction_cone_direction(inward_base, self.mu, rng)
        magnitude = rng.uniform(*FORCE_MAGNITUDE_RANGE_N)
        return ContactSpec(int(link), point, normal, magnitude * direction, start_step)

    def sample(self, rng: np.random.Generator) -> Scenario:
        q0 = self.sample_configuration(rng)
        self.kin.update(q0)
        pos, rot = self.kin.link_poses()
        start = 0
        # Drawn only when asked for: without onsets, a seed gives the scenarios it always
        # gave (datasets and evaluation seeds stay reproducible).
        if self.onset_fraction > 0 and rng.uniform() < self.onset_fraction:
            start = int(rng.integers(1, ONSET_MAX_STEP + 1))
        first = self._sample_contact(rng, pos, rot, set(), start)
        contacts = [first]
        if rng.uniform() >= self.single_fraction:
            contacts.append(self._sample_contact(rng, pos, rot, {first.link},
                                                 SECOND_CONTACT_STEP))
        return Scenario(q0, tuple(contacts))
