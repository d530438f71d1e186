"""The paper's simulation experiments on fresh scenarios, with the PF baseline beside.

For each held-out trajectory (seed S, trajectory j drawn from rng([S, j]), the same
simulator, sensors and DOB as the dataset):
- Experiment #1 (Table I): every dataset-style window (random stride), null-conditioned
  CDM; M-RMSE, classifier failure, QP errors per contact state; the same after the
  physics refinement; the Cramer-Rao bound on single-contact windows.
- Experiment #2: mean distance of the raw samples to the robot surface, with and without
  the SDF conditioning (the `nosdf` denoiser variant), and of the published cloud (the
  refined output, samples projected onto their links), on the same windows.
- Experiment #3 (Table III): the windows at the 16 ms rate (ends 59, 75, ..., 299)
  through Algorithm 2 (CDM-his), the last window alone with null-conditioning (CDM-null),
  and the particle filter on the same windows; metrics at the last window. Beside
  C-RMSE-j, the same over the true contacts j that no other place explains as well
  (`rival_contacts`: a second entry of its force's line of action, pushing, inside
  its cone, whose wrench is within 3 noise sigmas of the DOB's: on one link it is
  identical), and how many had such a rival: there no estimator can do better than
  choosing between them.
- Worlds (beyond the paper): the same experiments in a simulated world with a real
  robot's gaps (`cdm_ros.sim.world`: forces that vary, model error, sensor offsets),
  the estimators unchanged (`Evaluator(world=...)`, `cdm eval --worlds`).
- Contact onsets (beyond the paper, `run_onset_trajectory`): trajectories whose contact
  1 begins at a step in 1..60 (`ScenarioSampler(onset_fraction=1)`), and of them the
  windows in which it begins (in contact at the end, not at the start): what cdm_node
  sees at every onset. Null-conditioned CDM, raw and refined M-RMSE and classifier
  failure, as in Table I; the sampler draws from each onset trajectory's own stream, so
  these figures are the same alone (`--trajectories 1 --no-pf`) and beside the tables.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from cdm_ros.clustering import kmeans
from cdm_ros.constants import (
    CONTACT_STATES,
    LOOP_PERIOD_S,
    SIM_DT,
    STATE_SINGLE,
    TRAJECTORY_STEPS,
    WINDOW_STEPS,
)
from cdm_ros.dataset.generate import trajectory_rng
from cdm_ros.dataset.segments import TrajectoryGenerator, contact_state, window_ends
from cdm_ros.dataset.validate import observer_noise_sigma
from cdm_ros.estimation.dob import DisturbanceObserver
from cdm_ros.eval.crlb import location_bound
from cdm_ros.eval.visibility import all_visible, contact_snr
from cdm_ros.inference.engine import CDMEngine
from cdm_ros.inference.line_of_action import rival_contacts
from cdm_ros.inference.refinement import Refinement
from cdm_ros.inference.refining_engine import RefiningEngine
from cdm_ros.observation import Observation
from cdm_ros.qp.scoring import c_rmse, m_rmse
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import robot_surface
from cdm_ros.robot.vec import quat_wxyz
from cdm_ros.sim.scenario import ScenarioSampler
from cdm_ros.sim.simulator import Simulator, contact_truth
from cdm_ros.sim.world import CLEAN, World

LOOP_STEPS = round(LOOP_PERIOD_S / SIM_DT)
ONSET_SAMPLER_STREAM = 1
"""Third word of the seed of the sampler's stream in an onset trajectory."""
COVERAGE_M = 0.01
"""A true contact is covered when some published sample lies within this distance."""
TABLE3_ENDS = np.arange(WINDOW_STEPS - 1, TRAJECTORY_STEPS, LOOP_STEPS)
"""Window ends of CDM-his: 59, 75, ..., 299 (16 ms apart, the last at 300 ms)."""


@dataclass
class Window:
    """One observation and its ground truth at the window's end (base_link)."""

    obs: Observation
    w_hat: np.ndarray
    q: np.ndarray
    state: int
    links: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    forces: np.ndarray
    ages: np.ndarray
    """(n,) samples since each contact began (0: at the window's last sample)."""


def make_window(rec, w_hat: np.ndarray, end: int, second_start: int | None,
                kin: Kinematics, observer: DisturbanceObserver | None = None) -> Window:
    """The window ending at sample `end` of a recording, with its truth; with the
    observer that gave w_hat, its base F/T innovation at `end` too."""
    links, points, normals, forces = contact_truth(rec, end, kin)
    pos, rot = kin.link_poses()  # contact_truth updated kin to q[end]
    first = end - WINDOW_STEPS + 1
    innovation = None if observer is None else observer.innovation(
        rec.q[end], rec.qd[end], rec.tau_joint[end], rec.wrench_mount[end], w_hat[end])
    obs = Observation(w_hat[first: end + 1], rec.q[end], pos, quat_wxyz(rot), rec.q[first],
                      innovation)
    starts = np.array([c.start_step for c in rec.scenario.contacts], dtype=int)
    ages = end - starts[rec.active[end]]  # the contacts contact_truth returned, in order
    return Window(obs, w_hat[end], rec.q[end], contact_state(end, second_start), links,
                  points, normals, forces, ages)


@dataclass
class Results:
    """Per-metric lists, reduced by `summary`."""

    table1: dict = field(default_factory=lambda: defaultdict(lambda: defaultdict(list)))
    table1_refined: dict = field(default_factory=lambda: defaultdict(lambda: defaultdict(list)))
    table3: dict = field(default_factory=lambda: defaultdict(lambda: defaultdict(list)))
    surface: dict = field(default_factory=lambda: defaultdict(list))
    latency: list = field(default_factory=list)
    latency_refined: list = field(default_factory=list)
    crlb: dict = field(default_factory=lambda: defaultdict(list))
    onset: dict = field(default_factory=lambda: defaultdict(list))
    examples: dict = field(default_factory=dict)


class Evaluator:
    """Runs the experiments trajectory by trajectory (see the module docstring)."""

    def __init__(self, engine: CDMEngine, engine_nosdf: CDMEngine | None,
                 particle_filter=None, refinement: Refinement | None = None,
                 world: World = CLEAN) -> None:
        self.engine, self.engine_nosdf = engine, engine_nosdf
        self.pf = particle_filter
        self.refinement = refinement or Refinement()
        self.refining = RefiningEngine(engine, self.refinement)
        self.checker = self.refinement.checker
        self.world = world
        self.generator = TrajectoryGenerator(simulator=Simulator(world=world))
        self.observer = self.generator.dob
        """Gives each window's base F/T innovation (stateless; any generator's would do)."""
        self._onset_generator: TrajectoryGenerator | None = None  # built when first used
        self.kin = Kinematics()
        self.surface = robot_surface()
        self.results = Results()
        self.dob_sigma = observer_noise_sigma()
        """(13,) the DOB output's noise, for Table III's identifiability flag."""

    def run_trajectory(self, seed: int, index: int) -> None:
        rng = trajectory_rng(seed, index)
        scenario, rec, w_hat = self.generator.simulate(rng)
        second = scenario.contacts[1].start_step if len(scenario.contacts) > 1 else None
        for end in window_ends(rng):
            self._table1(make_window(rec, w_hat, int(end), second, self.kin, self.observer))
        self._table3([make_window(rec, w_hat, int(e), second, self.kin, self.observer)
                      for e in TABLE3_ENDS])

    def run_onset_trajectory(self, seed: int, index: int) -> None:
        """The windows of one onset trajectory in which contact 1 begins (module doc)."""
        if self._onset_generator is None:
            self._onset_generator = TrajectoryGenerator(ScenarioSampler(onset_fraction=1.0))
        rng = trajectory_rng(seed, index)
        scenario, rec, w_hat = self._onset_generator.simulate(rng)
        start = scenario.contacts[0].start_step
        second = scenario.contacts[1].start_step if len(scenario.contacts) > 1 else None
        r = self.results.onset
        # The sampler draws from a stream of this trajectory's own, so the onset figures
        # do not depend on what the engine sampled before (the main tables run first).
        main_stream, self.engine.rng = self.engine.rng, np.random.default_rng(
            [seed, index, ONSET_SAMPLER_STREAM])
        try:
            for end in window_ends(rng):
                if not start <= end < start + WINDOW_STEPS - 1:
                    continue  # no contact yet, or in contact over the whole window
                win = make_window(rec, w_hat, int(end), second, self.kin, self.observer)
                est = self.engine.infer(win.obs)
                refined = self.refinement(est, win.q, win.w_hat, window=win.obs.wrench,
                                          window_q_first=win.obs.q_first,
                                          innovation=win.obs.base_innovation)
                r["m_rmse"].append(m_rmse(est.samples_base, win.points))
                r["m_rmse_refined"].append(m_rmse(refined.cloud_base, win.points))
                r["failure"].append(est.n_contacts != len(win.links))
        finally:
            self.engine.rng = main_stream

    # --- Experiment #1 and #2 -----------------------------------------------------------
    def _table1(self, win: Window) -> None:
        r = self.results
        name = CONTACT_STATES[win.state]
        est = self.engine.infer(win.obs)  # null-conditioning
        r.latency.append(est.latency_ms)
        visible = self._visible(win)
        self._score(r.table1[name], est.samples_base, est.n_contacts, win, visible)
        refined = self.refinement(est, win.q, win.w_hat, window=win.obs.wrench,
                                  window_q_first=win.obs.q_first,
                                  innovation=win.obs.base_innovation)
        r.latency_refined.append(est.latency_ms + refined.latency_ms)
        # The refined output is what cdm_node publishes: the 64 samples projected onto
        # their links, the refined points in place of the samples they started from.
        self._score(r.table1_refined[name], refined.cloud_base, refined.n_contacts, win,
                    visible, published=refined.centers_base)
        r.surface["with_sdf"].append(self._surface_distance(est.samples_base, win.q))
        r.surface["published"].append(self._surface_distance(refined.cloud_base, win.q))
        if self.engine_nosdf is not None:
            plain = self.engine_nosdf.infer(win.obs)
            r.surface["without_sdf"].append(self._surface_distance(plain.samples_base, win.q))
        if win.state == STATE_SINGLE:
            self.kin.update(win.q)
            bound = location_bound(self.kin, int(win.links[0]), win.points[0], win.normals[0],
                                   win.forces[0])
            r.crlb["bound"].append(bound)
            r.crlb["c_rmse"].append(float(np.linalg.norm(est.centers_base[0] - win.points[0]))
                                    if est.n_contacts == 1 else np.nan)
            r.crlb["c_rmse_refined"].append(float(np.linalg.norm(refined.centers_base[0]
                                                                  - win.points[0]))
                                            if refined.n_contacts == 1 else np.nan)
        r.examples.setdefault(name, (win, est, refined))

    def _visible(self, win: Window) -> bool:
        """Whether the DOB has seen every contact of the window (`all_visible`)."""
        self.kin.update(win.q)
        return all_visible(contact_snr(self.kin, win.links, win.points, win.forces,
                                       win.ages, self.dob_sigma))

    def _score(self, table: dict, samples: np.ndarray, n_pred: int, win: Window,
               visible: bool, published: np.ndarray | None = None) -> None:
        """Paper's Table I columns (the QP scores the k-means centres of the samples);
        coverage: every true contact has a sample within COVERAGE_M; visible: whether
        the DOB has seen every contact (`cdm_ros.eval.visibility`); with `published`
        (n_c, 3), the centres cdm_node publishes (its markers), their QP error too."""
        qp = self.checker.check(win.q, win.w_hat, _centres(samples, n_pred))
        table["visible"].append(visible)
        table["m_rmse"].append(m_rmse(samples, win.points))
        table["failure"].append(n_pred != len(win.links))
        table["qp_error"].append(qp.error)
        table["jts_error"].append(qp.jts_error)
        table["base_f_error"].append(qp.base_f_error)
        table["base_t_error"].append(qp.base_t_error)
        near = np.linalg.norm(win.points[:, None] - samples[None], axis=2).min(axis=1)
        table["coverage"].append(bool(np.all(near <= COVERAGE_M)))
        if published is not None:
            table["qp_error_published"].append(self.checker.check(win.q, win.w_hat,
                                                                  published).error)

    def _surface_distance(self, samples: np.ndarray, q: np.ndarray) -> float:
        self.kin.update(q)
        pos, rot = self.kin.link_poses()
        dist, _, _ = self.surface.signed_distance_base(samples, pos, rot)
        return float(np.abs(dist).min(axis=1).mean())

    # --- Experiment #3 ----------------------------------------------------------------
    def _table3(self, windows: list[Window]) -> None:
        """CDM-his and CDM-his-refined from one Algorithm 2 run (the refined output keeps
        its own history, `RefiningEngine`), CDM-null, and the PF. C-RMSE scores the
        k-means centres of each output's samples (k = true count), except the refined
        output, whose published centres (the best refined candidate) are scored when it
        predicts the true count."""
        r, last = self.results, windows[-1]
        self.refining.reset_history()
        for win in windows:
            est, refined = self.refining.refine_step(win.obs)
        null = self.engine.infer(last.obs)
        outputs = {"cdm_his": (est.samples_base, None),
                   "cdm_null": (null.samples_base, None),
                   "cdm_his_refined": (refined.cloud_base,
                                       refined.centers_base)}
        if self.pf is not None:
            self.pf.reset()
            for win in windows:
                pf_est = self.pf.update(win.q, win.w_hat)
            outputs["pf"] = (pf_est.points_base, None)
        ambiguous = [float(len(rival_contacts(self.kin, self.surface, int(link), point,
                                              force, self.dob_sigma)[0]) > 0)
                     for link, point, force in zip(last.links, last.points, last.forces)]
        for name, (samples, centres) in outputs.items():
            for key, value in score_table3_output(samples, centres, last.points).items():
                r.table3[name][key].append(value)
            for j in (0, 1):  # a contact that is not there has no rival
                r.table3[name][f"ambiguous_{j + 1}"].append(
                    ambiguous[j] if j < len(ambiguous) else 0.0)
            r.table3[name]["n_true"].append(float(len(last.points)))
        r.examples.setdefault("table3", (last, est, {k: v[0] for k, v in outputs.items()}))


def score_table3_output(samples: np.ndarray, centres: np.ndarray | None,
                        truth: np.ndarray) -> dict[str, float]:
    """One Table III output scored: m_rmse, c_rmse_1, c_rmse_2 (m; NaN where undefined),
    failed (1.0 when the output has fewer points than true contacts, which then get no
    C-RMSE: a method's failure, counted, never a crash) and wrong_count (1.0 when the
    method's own centres are not one per true contact; its samples' k-means centres are
    scored instead).

    samples (N, 3) m; centres (k, 3) m or None (then the k-means centres of the samples,
    k = the true count); truth (n_true, 3) m; base_link.
    """
    samples = np.asarray(samples, dtype=float).reshape(-1, 3)
    n_true = len(truth)
    out = {"m_rmse": m_rmse(samples, truth) if len(samples) else np.nan,
           "c_rmse_1": np.nan, "c_rmse_2": np.nan, "failed": float(len(samples) < n_true),
           "wrong_count": float(centres is not None and len(centres) != n_true)}
    if out["failed"]:
        return out
    if centres is None or len(centres) != n_true:
        centres = _centres(samples, n_true)
    errors = c_rmse(centres, truth)[0]
    out["c_rmse_1"] = float(errors[0])
    out["c_rmse_2"] = float(errors[1]) if len(errors) > 1 else np.nan
    return out


def _centres(samples: np.ndarray, k: int) -> np.ndarray:
    return kmeans(samples, k, seed=0).centers if len(samples) > k else samples


def summary(results: Results) -> dict:
    """The JSON report (distances in cm, errors in N m / N, rates in %)."""

    def table(rows: dict) -> dict:
        out = {}
        for name in CONTACT_STATES:
            t = rows.get(name)
            if not t:
                out[name] = {"n": 0}
                continue
            out[name] = {
                "n": len(t["m_rmse"]),
                "m_rmse_cm": _mean(t["m_rmse"], 100),
                "failure_rate_pct": _mean(t["failure"], 100),
                "qp_error": _mean(t["qp_error"]), "jts_error": _mean(t["jts_error"]),
                "base_f_error": _mean(t["base_f_error"]),
                "base_t_error": _mean(t["base_t_error"]),
                "qp_error_median": _median(t["qp_error"]),
                "coverage_1cm_pct": _mean(t["coverage"], 100),
            }
            if t.get("visible"):  # the windows whose every contact the DOB has seen
                seen = np.asarray(t["visible"], dtype=bool)
                out[name]["n_visible"] = int(seen.sum())
                out[name]["m_rmse_visible_cm"] = _mean(np.asarray(t["m_rmse"])[seen], 100)
                out[name]["failure_rate_visible_pct"] = _mean(
                    np.asarray(t["failure"], dtype=float)[seen], 100)
            if t.get("qp_error_published"):
                out[name]["qp_error_published"] = _mean(t["qp_error_published"])
                out[name]["qp_error_published_median"] = _median(t["qp_error_published"])
        return out

    t3 = {}
    for name, rows in results.table3.items():
        t3[name] = {"n": len(rows["m_rmse"]), "m_rmse_cm": _mean(rows["m_rmse"], 100),
                    "c_rmse_1_cm": _mean(rows["c_rmse_1"], 100),
                    "c_rmse_2_cm": _mean(rows["c_rmse_2"], 100),
                    "failed": int(sum(rows["failed"])),
                    "wrong_count": int(sum(rows["wrong_count"]))}
        t3[name]["dual"] = int(np.sum(np.asarray(rows.get("n_true", []), float) == 2))
        for j in (1, 2):  # the contacts another place explains as well, and the others
            flags = np.asarray(rows.get(f"ambiguous_{j}", []), dtype=bool)
            errors = np.asarray(rows[f"c_rmse_{j}"], dtype=float)
            t3[name][f"ambiguous_{j}"] = int(flags.sum())
            t3[name][f"c_rmse_{j}_identifiable_cm"] = (
                _mean(errors[~flags], 100) if len(flags) == len(errors) else None)
    bound = np.array(results.crlb["bound"])
    ratio = np.array(results.crlb["c_rmse"]) / bound if len(bound) else np.array([])
    ratio_ref = np.array(results.crlb["c_rmse_refined"]) / bound if len(bound) else np.array([])
    return {
        "table1": table(results.table1),
        "table1_refined": table(results.table1_refined),
        "surface_distance_cm": {k: _mean(results.surface.get(k, []), 100)
                                for k in ("with_sdf", "without_sdf", "published")},
        "table3": t3,
        "latency_ms": _percentiles(results.latency),
        "latency_refined_ms": _percentiles(results.latency_refined),
        "onset": {"n": len(results.onset["m_rmse"]),
                  "m_rmse_cm": _mean(results.onset["m_rmse"], 100),
                  "m_rmse_refined_cm": _mean(results.onset["m_rmse_refined"], 100),
                  "failure_rate_pct": _mean(results.onset["failure"], 100)},
        "crlb": {"n": len(bound),
                 "median_bound_cm": float(np.median(bound) * 100) if len(bound) else None,
                 "median_error_ratio": _median(ratio),
                 "median_error_ratio_refined": _median(ratio_ref)},
    }


def _mean(values, scale: float = 1.0) -> float | None:
    """Mean of the finite values times scale; None when there are none."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean() * scale) if len(v) else None


def _median(values) -> float | None:
    """Median of the finite values; None when there are none."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if len(v) else None


def _percentiles(values: list) -> dict:
    if not values:
        return {"p50": None, "p99": None}
    v = np.asarray(values)
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99))}
