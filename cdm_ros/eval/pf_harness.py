"""The particle filter baseline on simulated trajectories, as Exp. #3 feeds it: one
update per 16 ms window (`WINDOW_ENDS`), errors of its single solution per contact.
"""

from __future__ import annotations

import time

import numpy as np

from cdm_ros.constants import SECOND_CONTACT_STEP
from cdm_ros.estimation.dob import DisturbanceObserver
from cdm_ros.eval.particle_filter import DEFAULT_N_PARTICLES, WINDOW_ENDS, ContactParticleFilter
from cdm_ros.qp.scoring import c_rmse, m_rmse
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.sim.scenario import ScenarioSampler
from cdm_ros.sim.simulator import Recording, Simulator


def localization_errors(est_points: np.ndarray, truth: np.ndarray
                        ) -> tuple[float, np.ndarray]:
    """M-RMSE-style and C-RMSE-style errors (m) of a single solution.

    est_points (n_e, 3), truth (n_t, 3), base_link. M: the mean over true contacts of
    the distance to the nearest estimated contact (`qp.scoring.m_rmse` with the
    estimate as the samples). C (n_t,): per true contact, in the truth's order, the
    distance to its estimate under the one-to-one assignment with the lowest total
    distance (`qp.scoring.c_rmse` with the estimate as the centres); where the filter
    gives fewer contacts than there are, each true contact takes its nearest estimate.
    """
    est = np.asarray(est_points, float).reshape(-1, 3)
    truth = np.asarray(truth, float).reshape(-1, 3)
    if len(est) >= len(truth):
        c = c_rmse(est, truth)[0]
    else:
        c = np.linalg.norm(truth[:, None] - est[None], axis=2).min(axis=1)
    return m_rmse(est, truth), c


def simulate_windows(sampler: ScenarioSampler, simulator: Simulator,
                     observer: DisturbanceObserver, rng: np.random.Generator,
                     n_contacts: int | None = None
                     ) -> tuple[Recording, np.ndarray, np.ndarray]:
    """One simulated trajectory as the filter sees it: the recording, q (16, 7) rad and
    the DOB's W_hat (16, 13) at WINDOW_ENDS. n_contacts: 1 or 2 to redraw scenarios
    until one has that many contacts (contact 1 from step 0, contact 2 from 150)."""
    while True:
        scenario = sampler.sample(rng)
        if n_contacts is None or len(scenario.contacts) == n_contacts:
            break
    rec = simulator.rollout(scenario, rng)
    w = observer.run(rec.q, rec.qd, rec.tau_joint, rec.wrench_mount)
    return rec, rec.q[WINDOW_ENDS], w[WINDOW_ENDS]


def evaluate(n_single: int = 30, n_dual: int = 30, seed: int = 0,
             n_particles: int = DEFAULT_N_PARTICLES) -> dict:
    """Exp. #3-style numbers of the filter at the last window, on n_single single-
    and n_dual dual-contact simulated trajectories (scenarios drawn with `seed`, the
    filter seeded with it too): M-RMSE and C-RMSE (cm, median and mean), how often the
    estimate has the true n_c, second-set starts, and the time per update (ms)."""
    from cdm_ros.estimation.dob import DisturbanceObserver
    from cdm_ros.sim.scenario import ScenarioSampler
    from cdm_ros.sim.simulator import Simulator, contact_truth

    sampler, sim, dob, kin = ScenarioSampler(), Simulator(), DisturbanceObserver(), Kinematics()
    pf = ContactParticleFilter(n_particles=n_particles, seed=seed)
    rng = np.random.default_rng(seed)
    out: dict = {}
    times: dict[int, list[float]] = {1: [], 2: []}  # by the sets the update ran with
    for name, n_traj, n_c in (("single", n_single, 1), ("dual", n_dual, 2)):
        m_err, c_err, n_ok, starts, early = [], [], 0, [], 0
        for _ in range(n_traj):
            rec, qs, ws = simulate_windows(sampler, sim, dob, rng, n_c)
            pf.reset()
            ests = []
            for q, w in zip(qs, ws):
                n_sets, t0 = pf.n_sets, time.perf_counter()
                ests.append(pf.update(q, w))
                times[n_sets].append(time.perf_counter() - t0)
            truth = contact_truth(rec, int(WINDOW_ENDS[-1]), kin)[1]
            m, c = localization_errors(ests[-1].points_base, truth)
            m_err.append(m)
            c_err.append(c)
            n_ok += ests[-1].n_c == n_c
            started = [int(WINDOW_ENDS[i]) for i, e in enumerate(ests) if e.started_second]
            starts.append(started[0] if started else -1)
            early += any(s < SECOND_CONTACT_STEP for s in started)
        c_arr = np.array(c_err)
        out[name] = {
            "trajectories": n_traj,
            "m_rmse_cm_median": 100 * float(np.median(m_err)),
            "m_rmse_cm_mean": 100 * float(np.mean(m_err)),
            "m_rmse_cm_max": 100 * float(np.max(m_err)),
            "c_rmse_cm_median": (100 * np.median(c_arr, axis=0)).round(3).tolist(),
            "c_rmse_cm_mean": (100 * np.mean(c_arr, axis=0)).round(3).tolist(),
            "n_c_correct": n_ok,
            "second_set_started_before_150": early,
            "first_start_step": starts,
        }
    for key, t in (("update_ms", times[1] + times[2]), ("update_ms_one_set", times[1]),
                   ("update_ms_two_sets", times[2])):
        t = 1e3 * np.array(t)
        out[key] = {"median": float(np.median(t)), "mean": float(t.mean()),
                    "p95": float(np.percentile(t, 95)), "n": len(t)}
    return out
