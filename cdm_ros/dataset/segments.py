"""One trajectory -> dataset samples: simulate, observe, cut 60 ms windows, label.

This is the same chain the ROS nodes run (sim -> sensors -> DOB), so the model is
trained on what cdm_node sees. Sample layout: see `shards.SAMPLE_FIELDS`.
"""

from __future__ import annotations

import numpy as np

from cdm_ros.constants import (
    SEGMENT_STRIDE_RANGE,
    STATE_SINGLE,
    STATE_STEADY_DUAL,
    STATE_TRANS_DUAL,
    TRAJECTORY_STEPS,
    WINDOW_STEPS,
)
from cdm_ros.estimation.dob import DisturbanceObserver
from cdm_ros.robot.contact_wrench import contact_wrench
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.vec import quat_wxyz
from cdm_ros.sim.scenario import Scenario, ScenarioSampler
from cdm_ros.sim.simulator import Recording, Simulator, contact_truth

MAX_CONTACTS = 2


def window_ends(rng: np.random.Generator, steps: int = TRAJECTORY_STEPS) -> np.ndarray:
    """Last sample index of each window: the first window starts uniformly in
    [0, min stride), then each next one a random stride of 15-45 samples later."""
    lo, hi = SEGMENT_STRIDE_RANGE
    start = int(rng.integers(0, lo))
    ends = []
    while start + WINDOW_STEPS <= steps:
        ends.append(start + WINDOW_STEPS - 1)
        start += int(rng.integers(lo, hi + 1))
    return np.array(ends, dtype=int)


def contact_state(window_end: int, second_start: int | None) -> int:
    """single / trans_dual / steady_dual of the window ending at `window_end`."""
    if second_start is None or second_start > window_end:
        return STATE_SINGLE
    if second_start > window_end - WINDOW_STEPS + 1:
        return STATE_TRANS_DUAL
    return STATE_STEADY_DUAL


class TrajectoryGenerator:
    """Holds the simulator, observer and kinematics of one worker process."""

    def __init__(self, sampler: ScenarioSampler | None = None,
                 simulator: Simulator | None = None) -> None:
        self.sampler = sampler or ScenarioSampler()
        self.sim = simulator or Simulator()
        self.dob = DisturbanceObserver()
        self.kin = Kinematics()

    def simulate(self, rng: np.random.Generator) -> tuple[Scenario, Recording, np.ndarray]:
        """Draw a scenario, roll it out; returns it, the recording and W_ext_hat (S, 13)."""
        scenario = self.sampler.sample(rng)
        rec = self.sim.rollout(scenario, rng)
        w_hat = self.dob.run(rec.q, rec.qd, rec.tau_joint, rec.wrench_mount)
        return scenario, rec, w_hat

    def samples(self, rng: np.random.Generator, trajectory: int) -> dict[str, np.ndarray]:
        """All windows of one new trajectory, as arrays with a leading sample axis
        (windows that end before contact 1 begins are dropped: no contact to locate)."""
        scenario, rec, w_hat = self.simulate(rng)
        ends = window_ends(rng)
        ends = ends[rec.active[ends].any(axis=1)]
        starts = np.array([c.start_step for c in scenario.contacts])
        second = scenario.contacts[1].start_step if len(scenario.contacts) > 1 else None
        n = len(ends)
        lags = np.arange(-WINDOW_STEPS + 1, 1)
        out = {
            "wrench": w_hat[ends[:, None] + lags].astype(np.float32),
            "wrench_true": np.zeros((n, 13), np.float32),
            "q": rec.q[ends].astype(np.float32),
            "link_pos": np.zeros((n, 7, 3), np.float32),
            "link_quat": np.zeros((n, 7, 4), np.float32),
            "contact_points": np.full((n, MAX_CONTACTS, 3), np.nan, np.float32),
            "contact_forces": np.full((n, MAX_CONTACTS, 3), np.nan, np.float32),
            "contact_normals": np.full((n, MAX_CONTACTS, 3), np.nan, np.float32),
            "contact_links": np.full((n, MAX_CONTACTS), -1, np.int8),
            "n_contacts": np.zeros(n, np.int8),
            "first_contact": np.zeros((n, 3), np.float32),
            "state": np.array([contact_state(int(e), second) for e in ends], np.int8),
            "trajectory": np.full(n, trajectory, np.int64),
            "step": ends.astype(np.int16),
            # the latest contact onset at or before the window's end
            "onset_step": np.array([starts[starts <= e].max() for e in ends], np.int16),
        }
        rot_all = np.zeros((n, 7, 3, 3))
        for i, e in enumerate(ends):
            links, points, normals, forces = contact_truth(rec, int(e), self.kin)
            pos, rot_all[i] = self.kin.link_poses()  # contact_truth updated kin to q[e]
            out["link_pos"][i] = pos
            n_c = len(links)
            out["n_contacts"][i] = n_c
            out["contact_points"][i, :n_c] = points
            out["contact_forces"][i, :n_c] = forces
            out["contact_normals"][i, :n_c] = normals
            out["contact_links"][i, :n_c] = links
            out["first_contact"][i] = points[0]  # contact 1 is active in every window kept
            out["wrench_true"][i] = contact_wrench(self.kin, links, points, forces)
        out["link_quat"][:] = quat_wxyz(rot_all.reshape(-1, 3, 3)).reshape(n, 7, 4)
        return out
