"""qp_checker_node's logic without ROS: the DOB estimate and q at a stamp, then the QP.

The node feeds every /joint_states (q), /external_joint_torque and /external_base_wrench
sample; they are joined by stamp and kept for `buffer_s` (a short history keyed by
stamp). Each /contact_samples message (joined by stamp with its /contact_markers, whose
count of SPHERE markers is the predicted n_c) is scored at its own stamp with
`cdm_ros.qp.scoring.score_samples` (the QP library: k-means clusters and best of
samples, eq. (2) with the friction cone). A cloud whose stamp is not (yet) in the
history waits until the history has passed its stamp, then is dropped as
"no_dob_sample".

`report()` turns a score into the /contact_score layout (msg_conventions.md): one
status per reading of the samples ("clusters", "best_of_samples") plus "samples".
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cdm_ros.runtime.pairing import StampJoiner
from cdm_ros.runtime.stats import LatencyStats, ReasonCounter

Q, TAU, WRENCH = 0, 1, 2
SAMPLES, MARKERS = 0, 1


@dataclass
class ScoreRequest:
    stamp_ns: int
    samples_base: np.ndarray
    """(n_p, 3) m, base_link."""
    n_c: int


@dataclass
class Scored:
    stamp_ns: int
    n_c: int
    score: Any
    """cdm_ros.qp.scoring.SampleScore"""
    solve_ms: float


@dataclass
class QPStats:
    scored: int = 0
    dropped: ReasonCounter = field(default_factory=ReasonCounter)
    solve: LatencyStats = field(default_factory=LatencyStats)


class QPRuntime:
    """History of (q, W_ext_hat) by stamp and the pending clouds; see module docstring."""

    def __init__(self, checker=None, buffer_s: float = 1.0, tolerance_ns: int = 0,
                 top_m: int | None = None, seed: int = 0, max_pending: int = 32) -> None:
        if checker is None:
            from cdm_ros.qp.checker import QPChecker

            checker = QPChecker()
        self.checker = checker
        self.buffer_ns = round(buffer_s * 1e9)
        self.inputs = StampJoiner(3, tolerance_ns)
        self.clouds = StampJoiner(2, 0)
        self.history: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self.pending: list[ScoreRequest] = []
        self.max_pending = max_pending
        self.top_m, self.seed = top_m, seed
        self.stats = QPStats()

    def restart(self) -> None:
        """A source restarted (its stamps jumped back): forget the pending joins and the
        (q, W_ext_hat) history; requests already queued for scoring stay."""
        self.inputs.reset()
        self.clouds.reset()
        self.history.clear()

    # --- inputs -----------------------------------------------------------------------
    def add_input(self, stream: int, stamp_ns: int, value: np.ndarray) -> None:
        """Q: q (7,) rad; TAU: tau_ext (7,) N m; WRENCH: [F_ext, T_ext] (6,) N, N m."""
        for joined in self.inputs.add(stream, stamp_ns, value):
            q, tau, wrench = joined.values
            self.history[joined.stamp_ns] = (np.asarray(q, float),
                                             np.concatenate([tau, wrench]).astype(float))
            oldest = joined.stamp_ns - self.buffer_ns
            while self.history and next(iter(self.history)) < oldest:
                self.history.popitem(last=False)

    def add_samples(self, stamp_ns: int, samples_base: np.ndarray) -> None:
        self._add_cloud(SAMPLES, stamp_ns, np.asarray(samples_base, float).reshape(-1, 3))

    def add_markers(self, stamp_ns: int, n_spheres: int) -> None:
        """n_spheres: SPHERE markers added in the array (0 for a DELETEALL only)."""
        if n_spheres > 0:  # no-contact arrays have no cloud to pair with
            self._add_cloud(MARKERS, stamp_ns, int(n_spheres))

    def _add_cloud(self, stream: int, stamp_ns: int, value) -> None:
        for joined in self.clouds.add(stream, stamp_ns, value):
            samples, n_c = joined.values
            self.pending.append(ScoreRequest(joined.stamp_ns, samples, n_c))
        if len(self.pending) > self.max_pending:
            drop = len(self.pending) - self.max_pending
            self.stats.dropped["backlog"] += drop
            del self.pending[:drop]

    def warm_up(self) -> None:
        """Load the surface meshes and distance trees now (about 1 s), not on the first
        cloud: one single and one dual score of a dummy cloud at q = 0."""
        from cdm_ros.qp.scoring import score_samples

        rng = np.random.default_rng(0)
        points = rng.normal([0.0, 0.0, 0.6], 0.05, (8, 3))
        w_hat = np.zeros(13)
        w_hat[7] = 10.0
        for n_c in (1, 2):
            score_samples(self.checker, np.zeros(7), w_hat, points, n_c, top_m=2)

    @property
    def newest_stamp_ns(self) -> int | None:
        return next(reversed(self.history)) if self.history else None

    # --- scoring ----------------------------------------------------------------------
    def ready_requests(self) -> list[ScoreRequest]:
        """Clouds whose stamp is in the history (removed from the pending list); clouds
        the history has passed without their stamp are dropped ("no_dob_sample")."""
        newest = self.newest_stamp_ns
        ready, waiting = [], []
        for req in self.pending:
            if req.stamp_ns in self.history:
                ready.append(req)
            elif newest is not None and newest > req.stamp_ns:
                self.stats.dropped["no_dob_sample"] += 1
            else:
                waiting.append(req)
        self.pending = waiting
        return ready

    def score(self, req: ScoreRequest) -> Scored:
        """Score one cloud at its stamp (the history must hold it)."""
        import time

        from cdm_ros.qp.scoring import DEFAULT_TOP_M, score_samples

        q, w_hat = self.history[req.stamp_ns]
        n_c = int(min(max(req.n_c, 1), 2))
        t0 = time.perf_counter()
        score = score_samples(self.checker, q, w_hat, req.samples_base, n_c, seed=self.seed,
                              top_m=self.top_m or DEFAULT_TOP_M)
        ms = (time.perf_counter() - t0) * 1e3
        self.stats.scored += 1
        self.stats.solve.add(ms)
        return Scored(req.stamp_ns, n_c, score, ms)


def _result_values(result, prefix_points: str = "point") -> dict[str, float]:
    values: dict[str, float] = {
        "qp_error": result.error, "jts_error_nm": result.jts_error,
        "base_f_error_n": result.base_f_error, "base_t_error_nm": result.base_t_error}
    c = result.contacts
    for i in range(len(c)):
        j = i + 1
        for axis, v in zip("xyz", c.points[i]):
            values[f"{prefix_points}_{j}_{axis}_m"] = float(v)
        values[f"link_{j}"] = int(c.links[i])
        for axis, v in zip("xyz", result.forces[i]):
            values[f"force_{j}_{axis}_n"] = float(v)
    return values


def report(scored: Scored) -> list[tuple[str, dict[str, float]]]:
    """The /contact_score statuses (name, values) of one scored cloud:

    - "clusters": the k-means centres of the samples (n_c of them) projected onto the
      surface, solved together: qp_error (the paper's QP error, mixed units),
      jts_error_nm, base_f_error_n, base_t_error_nm; per contact j = 1..n_c:
      center_j_{x,y,z}_m (raw centre), point_j_{x,y,z}_m (projected), link_j,
      force_j_{x,y,z}_n (the QP's force, N, base_link);
    - "best_of_samples": the same for the best samples themselves (qps: QPs solved);
    - "samples": n_samples, n_c, best/median single-contact qp_error over the samples,
      mean_projection_m (mean sample-to-surface distance), solve_ms.
    """
    s = scored.score
    clusters = _result_values(s.cluster.result)
    for i, centre in enumerate(s.cluster.centers):
        for axis, v in zip("xyz", centre):
            clusters[f"center_{i + 1}_{axis}_m"] = float(v)
    best = _result_values(s.best.result)
    best["qps"] = int(s.best.qps)
    errors = np.asarray(s.single.error)
    samples = {"n_samples": len(errors), "n_c": scored.n_c,
               "best_single_qp_error": float(errors.min()),
               "median_single_qp_error": float(np.median(errors)),
               "mean_projection_m": float(np.mean(s.samples.distance)),
               "solve_ms": scored.solve_ms}
    return [("clusters", clusters), ("best_of_samples", best), ("samples", samples)]
