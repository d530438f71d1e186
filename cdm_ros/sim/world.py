"""Simulated worlds with the gaps a real robot has (`cdm dataset --world`, `cdm eval --worlds`).

A dataset may mix worlds (`cdm dataset --world clean:0.5,all_gaps:0.5`): each trajectory
draws its world (`world_of_trajectory`).

The clean world is the paper's: every contact force a step held fixed for the whole
trajectory, the simulated robot exactly the estimators' URDF, sensors with white noise
only. The others each add one real-world gap (all may be combined in a `World`):

- varying_force: a contact ramps in linearly over 10-50 ms instead of stepping, then its
  magnitude drifts by up to +-30 % and its direction by up to 15 degrees, smoothly (a sum
  of two sinusoids per component with periods of 200-600 ms, random phases), always kept
  inside the friction cone (mu = 0.5) around the inward normal: a hand that pushes and
  wavers, never slips;
- model_error: the simulated link masses off by up to +-5 % (inertias scaled with them)
  and centres of mass off by up to 5 mm (uniform in a ball), while every estimator keeps
  the nominal URDF: the identification error of a real arm's inertial parameters;
- sensor_offsets: constant offsets on the joint torque sensors, uniform in +-0.3 N m
  (3 sigma of the simulator's noise, 0.1 N m), and a slowly drifting bias on the base
  F/T sensor: a starting bias of 0.5 N per force axis and 0.025 N m per torque axis
  (standard deviation; 2 counts of the ATI Mini85 SI-1900-80 resolution, 1/4 N and
  1/80 N m, the figures the noise model uses) that then wanders as a random walk by
  as much again per second. These sizes are this project's assumptions, stated relative to those
  resolutions: no drift or offset figure from a data sheet was at hand, and a real arm
  is re-biased at rest before use, which leaves offsets of this order.

Per-trajectory draws come from a stream of their own (`world_rng`), so the clean world
draws nothing extra and gives, for a seed, exactly the scenarios and noise it always gave.
Frames: forces in base_link (N); joint torques N m; the F/T reading [N, N m] at the mount.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from cdm_ros.constants import FRICTION_MU, SIM_DT

WORLD_STREAM = 7
"""Key of the world's own random stream beside the trajectory's."""


@dataclass(frozen=True)
class World:
    """What the simulated world adds to the clean one; every field 0 = the clean world.

    force_drift: relative magnitude amplitude; direction_drift_deg: angle amplitude;
    drift_period_s: (min, max) periods of the drift's sinusoids; ramp_s: (min, max)
    ramp-in time, (0, 0) = a step; mass_error: relative link-mass amplitude;
    com_error_m: radius of the centre-of-mass offset ball; joint_torque_offset_nm:
    half-width of the joint torque sensors' constant offsets; ft_bias_force_n,
    ft_bias_torque_nm: standard deviation of the F/T bias over a trajectory;
    ft_bias_time_s: time scale of the bias random walk.
    """

    name: str = "clean"
    force_drift: float = 0.0
    direction_drift_deg: float = 0.0
    drift_period_s: tuple[float, float] = (0.2, 0.6)
    ramp_s: tuple[float, float] = (0.0, 0.0)
    mass_error: float = 0.0
    com_error_m: float = 0.0
    joint_torque_offset_nm: float = 0.0
    ft_bias_force_n: float = 0.0
    ft_bias_torque_nm: float = 0.0
    ft_bias_time_s: float = 1.0

    @property
    def is_clean(self) -> bool:
        return self == replace(CLEAN, name=self.name)

    @property
    def varies_forces(self) -> bool:
        return self.force_drift > 0 or self.direction_drift_deg > 0 or self.ramp_s[1] > 0

    @property
    def perturbs_model(self) -> bool:
        return self.mass_error > 0 or self.com_error_m > 0

    @property
    def has_sensor_offsets(self) -> bool:
        return (self.joint_torque_offset_nm > 0 or self.ft_bias_force_n > 0
                or self.ft_bias_torque_nm > 0)


CLEAN = World()
WORLDS: dict[str, World] = {
    "clean": CLEAN,
    "varying_force": World("varying_force", force_drift=0.3, direction_drift_deg=15.0,
                           ramp_s=(0.01, 0.05)),
    "model_error": World("model_error", mass_error=0.05, com_error_m=0.005),
    "sensor_offsets": World("sensor_offsets", joint_torque_offset_nm=0.3,
                            ft_bias_force_n=0.5, ft_bias_torque_nm=0.025),
}
WORLDS["all_gaps"] = World("all_gaps", **{
    k: v for w in ("varying_force", "model_error", "sensor_offsets")
    for k, v in vars(WORLDS[w]).items() if k != "name" and v != getattr(CLEAN, k)})


def world_by_name(name: str) -> World:
    """The named world; ValueError listing the names for an unknown one."""
    try:
        return WORLDS[name]
    except KeyError:
        raise ValueError(f"unknown world {name!r}; one of {', '.join(WORLDS)}") from None


MIX_STREAM = 8
"""Key of the stream that picks each trajectory's world in a mix."""


def parse_world_mix(spec: str) -> dict[str, float]:
    """`name` or `name:weight,name:weight,...` -> {name: share}, shares summing to 1.

    ValueError (one line) for an unknown name, a bad or non-positive weight, or a name
    given twice. A mix gives each trajectory its own world (`world_of_trajectory`).
    """
    mix: dict[str, float] = {}
    for part in spec.split(","):
        name, _, weight = part.strip().partition(":")
        world_by_name(name)
        if name in mix:
            raise ValueError(f"world {name!r} given twice in {spec!r}")
        try:
            mix[name] = float(weight) if weight else 1.0
        except ValueError:
            raise ValueError(f"bad weight {weight!r} for world {name!r} in {spec!r}") from None
        if not mix[name] > 0:
            raise ValueError(f"weight of world {name!r} must be positive in {spec!r}")
    total = sum(mix.values())
    return {name: w / total for name, w in mix.items()}


def world_of_trajectory(mix: dict[str, float], seed: int, trajectory: int) -> str:
    """The world of trajectory j of a dataset with this seed: drawn from a stream of its
    own, so a one-world mix is that world exactly and the trajectory's draws are unchanged."""
    if len(mix) == 1:
        return next(iter(mix))
    u = np.random.default_rng([seed, trajectory, MIX_STREAM]).uniform()
    names, shares = list(mix), np.cumsum(list(mix.values()))
    return names[min(int(np.searchsorted(shares, u, side="right")), len(names) - 1)]


def world_rng(rng: np.random.Generator) -> np.random.Generator:
    """A stream for the world's draws, seeded from (not drawn from) the trajectory's rng:
    the trajectory's own stream is left exactly where it was."""
    seq = rng.bit_generator.seed_seq
    return np.random.default_rng([*np.atleast_1d(seq.entropy), *seq.spawn_key,
                                  WORLD_STREAM])


def _smooth_drift(rng: np.random.Generator, steps: int, period_s: tuple[float, float],
                  dims: int) -> np.ndarray:
    """(steps, dims) smooth signals in [-1, 1]: two sinusoids per dimension, random
    periods and phases, normalised by their summed amplitudes."""
    t = np.arange(steps)[:, None] * SIM_DT
    out = np.zeros((steps, dims))
    for _ in range(2):
        period = rng.uniform(*period_s, dims)
        phase = rng.uniform(0.0, 2 * np.pi, dims)
        out += np.sin(2 * np.pi * t / period + phase)
    return out / 2.0


def _into_cone(direction: np.ndarray, inward: np.ndarray, mu: float) -> np.ndarray:
    """Unit directions (S, 3) pulled back inside the friction cone around `inward`."""
    cos_max = 1.0 / np.sqrt(1.0 + mu * mu)
    along = direction @ inward
    tangent = direction - along[:, None] * inward
    t_norm = np.linalg.norm(tangent, axis=1)
    outside = along < cos_max * np.linalg.norm(direction, axis=1)
    sin_max = np.sqrt(1.0 - cos_max**2)
    fixed = cos_max * inward + sin_max * tangent / np.maximum(t_norm, 1e-12)[:, None]
    direction = np.where(outside[:, None], fixed, direction)
    return direction / np.linalg.norm(direction, axis=1, keepdims=True)


def force_profile(world: World, force_base: np.ndarray, inward_base: np.ndarray,
                  start_step: int, steps: int, rng: np.random.Generator) -> np.ndarray:
    """(steps, 3) force (N, base_link) of one contact over the trajectory: zero before
    `start_step`, then the world's ramp and drift around the nominal `force_base`."""
    out = np.zeros((steps, 3))
    n = steps - start_step
    if n <= 0:
        return out
    f = np.broadcast_to(np.asarray(force_base, dtype=float), (n, 3)).copy()
    if world.force_drift > 0 or world.direction_drift_deg > 0:
        drift = _smooth_drift(rng, n, world.drift_period_s, 3)
        norm = float(np.linalg.norm(force_base))
        unit = np.asarray(force_base, dtype=float) / norm
        helper = [1.0, 0.0, 0.0] if abs(unit[0]) < 0.9 else [0.0, 1.0, 0.0]
        t1 = np.cross(unit, helper)
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(unit, t1)
        # A tilt of tan(angle) sideways turns the direction by up to `angle`.
        tilt = np.tan(np.deg2rad(world.direction_drift_deg)) * (
            drift[:, 1:2] * t1 + drift[:, 2:3] * t2) / np.sqrt(2.0)
        direction = _into_cone(unit + tilt, np.asarray(inward_base, float), FRICTION_MU)
        f = (norm * (1.0 + world.force_drift * drift[:, 0]))[:, None] * direction
    if world.ramp_s[1] > 0:
        ramp_steps = max(1, round(rng.uniform(*world.ramp_s) / SIM_DT))
        f *= np.minimum(1.0, (np.arange(n) + 1) / ramp_steps)[:, None]
    out[start_step:] = f
    return out


@dataclass(frozen=True)
class ModelPerturbation:
    """Per-link relative mass change (7,) and centre-of-mass offset (7, 3) m, link frames."""

    mass_scale: np.ndarray
    com_offset_m: np.ndarray


def draw_model_perturbation(world: World, rng: np.random.Generator, n_links: int = 7
                            ) -> ModelPerturbation:
    scale = 1.0 + rng.uniform(-world.mass_error, world.mass_error, n_links)
    direction = rng.normal(size=(n_links, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    radius = world.com_error_m * rng.uniform(0.0, 1.0, n_links) ** (1.0 / 3.0)
    return ModelPerturbation(scale, direction * radius[:, None])


def sensor_offsets(world: World, steps: int, rng: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Offsets added to the readings: joint torques (steps, 7) N m (constant) and the
    F/T reading (steps, 6) [N, N m] (a random starting bias, then a random walk whose
    spread grows by the same standard deviation per `ft_bias_time_s`)."""
    tau = np.broadcast_to(rng.uniform(-world.joint_torque_offset_nm,
                                      world.joint_torque_offset_nm, 7), (steps, 7))
    sigma = np.array([world.ft_bias_force_n] * 3 + [world.ft_bias_torque_nm] * 3)
    # A random walk's spread after a time T is step_sigma * sqrt(T / dt).
    step_sigma = sigma * np.sqrt(SIM_DT / world.ft_bias_time_s)
    walk = np.cumsum(rng.normal(size=(steps, 6)) * step_sigma, axis=0)
    ft = walk + rng.normal(size=6) * sigma
    return np.array(tau), ft
