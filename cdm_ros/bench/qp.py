"""``cdm bench`` section "qp": latency of the QP checker of eq. (2).

Problems: N_PROBLEMS (1000) realistic ones from the scenario sampler (seeded): a
configuration, its true contacts, and W_hat = eq. (1) of the true forces plus
Gaussian noise at the DOB's output level (the sensor sigma times sqrt(K dt / 2) =
0.22, the first-order observer's attenuation of white noise). Half are n_c = 1 (the
first contact), half n_c = 2. Each candidate is the true contact, or with probability
1/2 a random surface point of the same link (a wrong candidate, so constraints are
active as they are when scoring CDM samples).

Timed per problem, from (q, W_hat, candidates) to the QPResult: Jacobians at the new
q, A_i, friction cones, the solve, and the error metrics:
- qp_us: the checker's default solver ("auto");
- qp_cpu_us: the same, thread CPU time (robust to a loaded machine);
- qp_proxsuite_us: solver "proxsuite" (ProxSuite dense QP, updated in place; these
  consecutive problems are unrelated, so it starts from the unconstrained optimum);
- qp_reference_us: the unoptimised pipeline, `Kinematics.update` +
  `wrench_matrices` + the ProxSuite QP (started from the unconstrained optimum, as
  the checker does for unrelated problems), for comparison;
- qp_batch64_us: `score_single` of 64 projected CDM-like samples (5 mm around the
  truth) as n_c = 1 candidates;
- qp_project64_us: projecting those 64 samples onto the surface (exact distances);
- qp_score64_us: `score_samples` of one CDM-like output (projection, k-means,
  clusters, best of samples).
Microseconds; each statistic over all problems and `repeats` passes.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable

import numpy as np

from cdm_ros.bench.timing import percentiles

N_PROBLEMS = 1000
DOB_ATTENUATION = 0.22
"""sqrt(K dt / 2) for K = 100 1/s, dt = 1 ms: the DOB's white-noise attenuation."""


def _stats(values_ns: list[int] | np.ndarray) -> dict[str, float]:
    return percentiles(np.asarray(values_ns, dtype=float) / 1e3, digits=2)


def _time_each(calls: list[Callable[[], object]], repeats: int, clock=time.perf_counter_ns
               ) -> np.ndarray:
    """Time each call, `repeats` passes, garbage collector off (as timeit does)."""
    out = []
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for _ in range(repeats):
            for call in calls:
                t0 = clock()
                call()
                out.append(clock() - t0)
    finally:
        if gc_was:
            gc.enable()
    return np.array(out)


def make_problems(n: int, seed: int = 0) -> list[dict]:
    """n problems (module docstring): dicts with q, w_hat, points, links, normals, and
    the truth (true_points, forces)."""
    from cdm_ros.robot.contact_wrench import contact_wrench
    from cdm_ros.robot.kinematics import Kinematics
    from cdm_ros.robot.surface import robot_surface, to_base
    from cdm_ros.sim.scenario import ScenarioSampler
    from cdm_ros.sim.sensors import DEFAULT_NOISE

    rng = np.random.default_rng(seed)
    sampler = ScenarioSampler(single_fraction=0.0)  # always two contacts; n_c=1 uses one
    surface = robot_surface()
    kin = Kinematics()
    sigma = DEFAULT_NOISE.sigma_wrench() * DOB_ATTENUATION
    problems = []
    for i in range(n):
        sc = sampler.sample(rng)
        contacts = sc.contacts[:1 + i % 2]
        kin.update(sc.q0)
        pos, rot = kin.link_poses()
        links = np.array([c.link for c in contacts])
        points = to_base(links, np.array([c.point_link for c in contacts]), pos, rot)
        normals = to_base(links, np.array([c.normal_link for c in contacts]), pos, rot,
                          points=False)
        forces = np.array([c.force_base for c in contacts])
        w_hat = contact_wrench(kin, links, points, forces) + rng.normal(size=13) * sigma
        cand_p, cand_n = points.copy(), normals.copy()
        wrong = rng.random(len(links)) < 0.5
        if wrong.any():
            _, p_l, n_l = surface.sample(int(wrong.sum()), rng, link_ids=links[wrong])
            cand_p[wrong] = to_base(links[wrong], p_l, pos, rot)
            cand_n[wrong] = to_base(links[wrong], n_l, pos, rot, points=False)
        problems.append({"q": sc.q0, "w_hat": w_hat, "points": cand_p, "links": links,
                         "normals": cand_n, "true_points": points, "forces": forces})
    return problems


def run_bench(repeats: int = 3, n_problems: int = N_PROBLEMS) -> dict:
    """The "qp" section: timings (module docstring) over n_problems, `repeats` passes."""
    from cdm_ros.qp.checker import QPChecker
    from cdm_ros.qp.friction_cone import pyramid
    from cdm_ros.qp.scoring import score_samples
    from cdm_ros.robot.contact_wrench import wrench_matrices
    from cdm_ros.robot.kinematics import Kinematics

    repeats = max(1, int(repeats))
    problems = make_problems(n_problems)
    auto, prox = QPChecker(solver="auto"), QPChecker(solver="proxsuite")
    ref_kin = Kinematics()

    def solve_with(checker: QPChecker, p: dict) -> Callable[[], object]:
        return lambda: checker.solve(p["q"], p["w_hat"], p["points"], p["links"],
                                     p["normals"])

    def reference(p: dict) -> Callable[[], object]:
        def call() -> object:
            ref_kin.update(p["q"])
            a = wrench_matrices(ref_kin, p["links"], p["points"])
            blk = a.transpose(1, 0, 2).reshape(13, -1)
            _, facets = pyramid(-p["normals"], prox.mu, prox.edges)
            return prox._solve_proxsuite(blk, p["w_hat"], facets, warm=False)
        return call

    for p in problems[:20]:  # warm-up: imports, caches, the QP objects
        solve_with(auto, p)()
        solve_with(prox, p)()
        reference(p)()
    n_c = np.array([len(p["links"]) for p in problems] * repeats)
    t_auto = _time_each([solve_with(auto, p) for p in problems], repeats)
    t_cpu = _time_each([solve_with(auto, p) for p in problems], repeats,
                       clock=time.thread_time_ns)
    t_prox = _time_each([solve_with(prox, p) for p in problems], repeats)
    t_ref = _time_each([reference(p) for p in problems], repeats)
    iters = [prox.solve(p["q"], p["w_hat"], p["points"], p["links"], p["normals"]).iterations
             for p in problems]

    # CDM-like outputs: 64 samples in 5 mm around the true contacts, split evenly.
    rng = np.random.default_rng(1)
    outputs = []
    for p in problems[:max(4, min(40, n_problems // 25))]:
        truth = p["true_points"]
        samples = (np.repeat(truth, 64 // len(truth), axis=0)
                   + rng.normal(0.0, 0.005, (64, 3)))
        outputs.append((p, samples, auto.project(p["q"], samples)))
    t_batch = _time_each([(lambda p=p, c=c: auto.score_single(p["q"], p["w_hat"], c))
                          for p, _, c in outputs], 5 * repeats)
    t_proj = _time_each([(lambda p=p, s=s: auto.project(p["q"], s))
                         for p, s, _ in outputs[:10]], repeats)
    t_score = _time_each([(lambda p=p, s=s: score_samples(auto, p["q"], p["w_hat"], s,
                                                          len(p["links"])))
                          for p, s, _ in outputs[:10]], 1)
    return {
        "qp_us": {**_stats(t_auto), "nc1": _stats(t_auto[n_c == 1]),
                  "nc2": _stats(t_auto[n_c == 2]), "solver": "auto"},
        "qp_cpu_us": {**_stats(t_cpu), "nc1": _stats(t_cpu[n_c == 1]),
                      "nc2": _stats(t_cpu[n_c == 2])},
        "qp_proxsuite_us": {**_stats(t_prox), "nc1": _stats(t_prox[n_c == 1]),
                            "nc2": _stats(t_prox[n_c == 2]),
                            "iterations_mean": round(float(np.mean(iters)), 2)},
        "qp_reference_us": {**_stats(t_ref), "nc1": _stats(t_ref[n_c == 1]),
                            "nc2": _stats(t_ref[n_c == 2])},
        "qp_batch64_us": _stats(t_batch),
        "qp_project64_us": _stats(t_proj),
        "qp_score64_us": _stats(t_score),
        "qp_problems": {"count": n_problems, "repeats": repeats,
                        "nc1": int(np.sum(n_c == 1) // repeats),
                        "nc2": int(np.sum(n_c == 2) // repeats)},
    }
