"""The simulated sensor stream of sim_driver_node, sample by sample (no ROS).

MuJoCo physics is precomputed one segment at a time and then replayed:
    rest(q0_1), scenario 1, rest(q0_2), scenario 2, ..., scenario N, rest(q0_N)
- a scenario segment is `Simulator.rollout` of a `ScenarioSampler` scenario: 300 samples
  at 1 kHz, contact 1 from its first sample, contact 2 (if any) from sample 150;
- a rest segment (`pause_s` long, none when 0) is the arm at rest, without contact, at
  the next scenario's configuration (the last one's for the final rest): the same
  rollout with no contact, with sensor noise. So every contact begins from rest and
  ends with resting readings, and the DOB sees it end before the next one begins. The
  arm jumps from one configuration to the next at the start of a rest segment (at rest
  on both sides, so the observers see no motion).
One `numpy.random.Generator(seed)` draws every scenario and all sensor noise, so a seed
gives the same stream every time.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from cdm_ros.constants import SIM_DT
from cdm_ros.sim.sensors import DEFAULT_NOISE, SensorNoise

MAX_CONTACTS = 2


@dataclass
class Segment:
    """S consecutive samples (1 kHz). Frames: base_link.

    kind: "scenario" or "rest"; scenario: 0-based index of the scenario it belongs to.
    q, qd (S, 7) rad, rad/s; tau_joint (S, 7) N m measured link-side joint torques;
    wrench_mount (S, 6) [N, N m] the F/T reading (wrench of the mount on base_link, at
    the base origin). n_contacts (S,), and per sample the active contacts (padded to 2):
    points (S, 2, 3) m, forces (S, 2, 3) N applied to the robot, links (S, 2) int (-1
    where unused).
    """

    kind: str
    scenario: int
    q: np.ndarray
    qd: np.ndarray
    tau_joint: np.ndarray
    wrench_mount: np.ndarray
    n_contacts: np.ndarray
    points: np.ndarray
    forces: np.ndarray
    links: np.ndarray

    def __len__(self) -> int:
        return len(self.q)

    def truth(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Active contacts at sample k: points (n, 3), forces (n, 3), links (n,)."""
        n = int(self.n_contacts[k])
        return self.points[k, :n], self.forces[k, :n], self.links[k, :n]


class SimStream:
    """Generates segments; `scenarios` 0 means forever."""

    def __init__(self, seed: int = 0, scenarios: int = 0, pause_s: float = 0.2,
                 noise: SensorNoise = DEFAULT_NOISE) -> None:
        from cdm_ros.robot.kinematics import Kinematics
        from cdm_ros.sim.scenario import ScenarioSampler
        from cdm_ros.sim.simulator import Simulator

        if scenarios < 0 or pause_s < 0:
            raise ValueError("scenarios and pause_s must be >= 0")
        self.rng = np.random.default_rng(seed)
        self.scenarios = scenarios
        self.pause_steps = round(pause_s / SIM_DT)
        self.sampler = ScenarioSampler()
        self.sim = Simulator(noise=noise)
        self.kin = Kinematics()

    def _segment(self, kind: str, index: int, scenario, steps: int | None = None) -> Segment:
        from cdm_ros.sim.simulator import contact_truth

        rec = (self.sim.rollout(scenario, self.rng) if steps is None
               else self.sim.rollout(scenario, self.rng, steps=steps))
        s = len(rec.q)
        n = np.zeros(s, dtype=int)
        points = np.zeros((s, MAX_CONTACTS, 3))
        forces = np.zeros((s, MAX_CONTACTS, 3))
        links = np.full((s, MAX_CONTACTS), -1, dtype=int)
        if len(scenario.contacts):
            for k in range(s):
                link, p, _, f = contact_truth(rec, k, self.kin)
                n[k] = len(link)
                points[k, :n[k]], forces[k, :n[k]], links[k, :n[k]] = p, f, link
        return Segment(kind, index, rec.q, rec.qd, rec.tau_joint, rec.wrench_mount, n,
                       points, forces, links)

    def _rest(self, index: int, q0: np.ndarray) -> Segment:
        from cdm_ros.sim.scenario import Scenario

        return self._segment("rest", index, Scenario(np.asarray(q0), ()), self.pause_steps)

    def segments(self) -> Iterator[Segment]:
        """rest, scenario, rest, scenario, ..., scenario, rest (module docstring)."""
        index = 0
        scenario = None
        while self.scenarios == 0 or index < self.scenarios:
            scenario = self.sampler.sample(self.rng)
            if self.pause_steps:
                yield self._rest(index, scenario.q0)
            yield self._segment("scenario", index, scenario)
            index += 1
        if scenario is not None and self.pause_steps:
            yield self._rest(index - 1, scenario.q0)
