"""MuJoCo rollout of a contact scenario: the arm held by joint impedance, forces applied.

Controller: joint impedance with gravity compensation,
    tau = K (q0 - q) - D qd + g(q),
K = 1000 N m/rad (joints 1-4) and 300 N m/rad (joints 5-7), D = 30 and 3 N m s/rad
(damping ratio about 0.5-1 at the large joints depending on the configuration, strongly
damped at the wrist's small inertia). A 25 N push deflects a joint by up to ~0.01 rad and
the arm settles within ~0.2 s, so windows after an onset see real transients.
The controller runs inside MuJoCo: the spring-damper as position actuators (implicit
integration of the damping keeps 1 kHz stable at the wrist) and g(q) as MuJoCo gravity
compensation routed through the actuators, so the joint torque sensors (MuJoCo
`jointactfrc`: the link-side torque each actuator transmits) read all of it, as a
real Gen3 would.

Contacts are applied, not collided: a point force in base_link, at a point fixed on the
link, through `xfrc_applied` of that body (force, and its moment about the body's centre
of mass). Collision detection is off. In the clean world the force is a step held fixed;
a `World` (`cdm_ros.sim.world`) can ramp and vary it, perturb the simulated links' masses
and centres of mass (the controller's gravity compensation follows the true robot; the
estimators keep the URDF), and add sensor offsets.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco.rollout import rollout

from cdm_ros.constants import TRAJECTORY_STEPS
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.loaders import (
    FT_FORCE_SENSOR,
    FT_TORQUE_SENSOR,
    JOINT_NAMES,
    LINK_NAMES,
    mujoco_spec,
    sensor_slices,
    torque_limits,
)
from cdm_ros.robot.surface import to_base
from cdm_ros.robot.vec import cross, skew
from cdm_ros.sim.scenario import Scenario
from cdm_ros.sim.sensors import DEFAULT_NOISE, SensorNoise
from cdm_ros.sim.world import (
    CLEAN,
    World,
    draw_model_perturbation,
    force_profile,
    sensor_offsets,
    world_rng,
)

STIFFNESS = np.array([1000.0] * 4 + [300.0] * 3)
"""Joint impedance stiffness (N m/rad)."""
DAMPING = np.array([30.0] * 4 + [3.0] * 3)
"""Joint impedance damping (N m s/rad)."""


def build_sim_model() -> mujoco.MjModel:
    """The Gen3 MuJoCo model plus the impedance controller's actuators, without geoms."""
    spec = mujoco_spec(contacts=False)
    # Nothing collides in this model and nothing draws it: its geoms (the links' convex
    # pieces) would only cost their poses at every step. The links'
    # inertias are the URDF's own, not the geoms', so the dynamics are the same to the bit.
    for body in spec.bodies:
        for geom in list(body.geoms):
            spec.delete(geom)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    for body in spec.bodies:
        if body.name in LINK_NAMES:
            body.gravcomp = 1.0
    for name, kp, kd, limit in zip(JOINT_NAMES, STIFFNESS, DAMPING, torque_limits()):
        spec.joint(name).actgravcomp = True
        act = spec.add_actuator(name=f"{name}_impedance", target=name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp, kv=kd)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-limit, limit]
    return spec.compile()


@dataclass
class Recording:
    """What one rollout produced, sampled at 1 kHz (S steps). Frames: base_link.

    q, qd: (S, 7) rad, rad/s: the state at each sample.
    tau_joint: (S, 7) measured link-side joint torques (N m), noise included.
    wrench_mount: (S, 6) measured F/T reading [N, N m]: the wrench the mount exerts on
    base_link, at the mount, noise included.
    active: (S, C) bool, which of the scenario's C contacts act at each sample.
    forces: (S, C, 3) N, base_link: the force each contact applies at each sample (zero
    while inactive; the scenario's constant force in the clean world).
    The contact ground truth at a sample comes from `contact_truth`.
    """

    scenario: Scenario
    q: np.ndarray
    qd: np.ndarray
    tau_joint: np.ndarray
    wrench_mount: np.ndarray
    active: np.ndarray
    forces: np.ndarray

    @property
    def link_ids(self) -> np.ndarray:
        return np.array([c.link for c in self.scenario.contacts], dtype=int)


def contact_truth(rec: Recording, step: int, kin: Kinematics
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Contacts active at `step`: link ids (n,), points (n, 3) m, outward normals (n, 3)
    and forces (n, 3) N, in base_link (exact forward kinematics of q[step])."""
    act = np.flatnonzero(rec.active[step])
    contacts = [rec.scenario.contacts[i] for i in act]
    links = np.array([c.link for c in contacts], dtype=int)
    kin.update(rec.q[step])
    pos, rot = kin.link_poses()
    p_link = np.array([c.point_link for c in contacts]).reshape(-1, 3)
    n_link = np.array([c.normal_link for c in contacts]).reshape(-1, 3)
    points = to_base(links, p_link, pos, rot)
    normals = to_base(links, n_link, pos, rot, points=False)
    forces = rec.forces[step, act].reshape(-1, 3)
    return links, points, normals, forces


def _rotation_increments(phi: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation matrices (S, 3, 3) of rotation vectors (S, 3)."""
    theta = np.linalg.norm(phi, axis=1)[:, None, None]
    k = skew(phi)
    safe = np.where(theta > 1e-12, theta, 1.0)
    a = np.where(theta > 1e-12, np.sin(safe) / safe, 1.0)
    b = np.where(theta > 1e-12, (1 - np.cos(safe)) / safe**2, 0.5)
    return np.eye(3) + a * k + b * (k @ k)


class Simulator:
    """Rolls scenarios out in MuJoCo (all steps in C through `mujoco.rollout`).

    The moment of a contact force about its body's centre of mass depends on the body's
    orientation, which is only known after simulating. So each scenario is rolled out
    twice: first with the orientation at t = 0, then with the orientation of the first
    pass (linearised from the joint deflection). The remaining error of the application
    point is second order in the deflection, a few micrometres.
    """

    def __init__(self, noise: SensorNoise = DEFAULT_NOISE, world: World = CLEAN) -> None:
        self.model = build_sim_model()
        self.data = mujoco.MjData(self.model)
        self.noise = noise
        self.world = world
        self.kin = Kinematics()
        s = sensor_slices(self.model)
        self._tau_idx = np.concatenate([np.arange(s[f"{j}_torque"].start,
                                                  s[f"{j}_torque"].stop) for j in JOINT_NAMES])
        self._ft_idx = np.r_[s[FT_FORCE_SENSOR], s[FT_TORQUE_SENSOR]]
        self._body_ids = np.array([self.model.body(n).id for n in LINK_NAMES])
        self._state_spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self._control_spec = mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_XFRC_APPLIED
        self._qpos_adr = slice(1, 1 + self.model.nq)  # after the time in the state vector
        self._qvel_adr = slice(1 + self.model.nq, 1 + self.model.nq + self.model.nv)

    def _initial_state(self, q0: np.ndarray) -> np.ndarray:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = q0
        self.data.ctrl[:] = q0
        mujoco.mj_forward(self.model, self.data)
        state = np.zeros(mujoco.mj_stateSize(self.model, self._state_spec))
        mujoco.mj_getState(self.model, self.data, state, self._state_spec)
        return state

    def _run(self, state0: np.ndarray, control: np.ndarray, steps: int
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q (S, 7), qd (S, 7) and sensor data (S, nsensordata), aligned per sample."""
        states, sens = rollout(self.model, self.data, state0, control[None],
                               control_spec=self._control_spec, nstep=steps)
        # rollout returns the state after each step and the sensors computed before it.
        q = np.vstack([state0[self._qpos_adr], states[0, :-1, self._qpos_adr]])
        qd = np.vstack([state0[self._qvel_adr], states[0, :-1, self._qvel_adr]])
        return q, qd, sens[0]

    def rollout(self, scenario: Scenario, rng: np.random.Generator,
                steps: int = TRAJECTORY_STEPS) -> Recording:
        """Simulate `steps` samples of the scenario; sensor noise drawn from rng, the
        world's own draws (if any) from `world_rng(rng)`."""
        q0 = np.asarray(scenario.q0, dtype=float)
        contacts = scenario.contacts
        active = np.arange(steps)[:, None] >= np.array([c.start_step for c in contacts])[None]
        self.kin.update(q0)
        _, rot0 = self.kin.link_poses()
        jac_w = self.kin.angular_jacobians()  # (7, 3, 7) at q0
        world = self.world
        wrng = None if world.is_clean else world_rng(rng)
        forces = np.where(active[:, :, None],
                          np.array([c.force_base for c in contacts])[None], 0.0)
        if world.varies_forces:
            forces = np.stack([force_profile(world, c.force_base,
                                             -(rot0[c.link] @ c.normal_link), c.start_step,
                                             steps, wrng) for c in contacts], axis=1)
        saved = None
        if world.perturbs_model:
            saved = self._perturb_model(draw_model_perturbation(world, wrng))
        try:
            q, qd, sens = self._apply_and_run(q0, contacts, forces, rot0, jac_w, steps)
        finally:
            if saved is not None:
                self.model.body_mass[:], self.model.body_inertia[:], \
                    self.model.body_ipos[:] = saved
        tau, ft = self.noise.corrupt(sens[:, self._tau_idx], sens[:, self._ft_idx], rng)
        if world.has_sensor_offsets:
            tau_offset, ft_offset = sensor_offsets(world, steps, wrng)
            tau, ft = tau + tau_offset, ft + ft_offset
        return Recording(scenario, q, qd, tau, ft, active, forces)

    def _perturb_model(self, p) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Scale the links' masses and inertias, move their centres of mass; returns the
        arrays to restore."""
        m = self.model
        saved = (m.body_mass.copy(), m.body_inertia.copy(), m.body_ipos.copy())
        ids = self._body_ids
        m.body_mass[ids] *= p.mass_scale
        m.body_inertia[ids] *= p.mass_scale[:, None]
        m.body_ipos[ids] += p.com_offset_m
        return saved

    def _apply_and_run(self, q0: np.ndarray, contacts, forces: np.ndarray, rot0: np.ndarray,
                       jac_w: np.ndarray, steps: int) -> tuple[np.ndarray, ...]:
        """Both passes of the rollout (class docstring); forces (S, C, 3) base_link."""
        state0 = self._initial_state(q0)
        ipos = self.model.body_ipos[self._body_ids]  # centres of mass, link frames
        nu = self.model.nu
        control = np.zeros((steps, nu + 6 * self.model.nbody))
        control[:, :nu] = q0
        xfrc = control[:, nu:].reshape(steps, self.model.nbody, 6)
        rotations = [np.broadcast_to(rot0[c.link], (steps, 3, 3)) for c in contacts]
        for second_pass in (False, True):
            xfrc[:] = 0.0
            for i, c in enumerate(contacts):
                body = self._body_ids[c.link]
                lever = rotations[i] @ (np.asarray(c.point_link) - ipos[c.link])
                xfrc[:, body, :3] += forces[:, i]
                xfrc[:, body, 3:] += cross(lever, forces[:, i])
            q, qd, sens = self._run(state0, control, steps)
            if not second_pass:
                rotations = [_rotation_increments((q - q0) @ jac_w[c.link].T) @ rot0[c.link]
                             for c in contacts]
        return q, qd, sens
