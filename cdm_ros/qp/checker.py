"""The QP checker of eq. (2): how well candidate contacts explain a measured wrench.

    QP(W_hat | r) = min_F || W_hat - sum_i A_i(q, r_i) F_i ||_W^2,  F_i in cone(r_i),

with A_i of eq. (1) (`cdm_ros.robot.contact_wrench.wrench_matrices`), the friction
cone as the inscribed pyramid of `friction_cone` (mu = FRICTION_MU, m = 8 edges), and
||x||_W^2 = x^T W x: W = identity as in the paper, or diag(1/sigma^2) for a noise-
weighted residual. The paper's metrics (Exp. #1) are those of W* = sum_i A_i F_i*:
the QP error ||W_hat - W*|| and its joint-torque (N m), base-force (N) and base-torque
(N m) parts, whatever W was minimised. All vectors in base_link.

Solvers (the same minimiser; tests hold them equal to 1e-6 N, or to 1e-4 N on
ill-conditioned contact pairs, where ProxSuite's 1e-9 residual tolerance leaves more
in the forces; the QP errors agree to 1e-9):
- "proxsuite": ProxSuite dense QP over the forces (3 n_c variables, m n_c facet
  inequalities), one QP object per n_c, updated in place, warm-started from the
  previous solution when the problem is near the previous one (WARM_START_Q_RAD).
  Its duality-gap check is on: without it ProxSuite 0.8 can stop where primal and
  dual residuals are tiny but complementarity is not (forces off by up to 1e-3 N on
  random problems).
- "auto" (default): Lawson-Hanson NNLS (scipy) over the pyramid edge weights, an
  exact active-set method that ends in a finite number of steps, several times faster
  per solve than ProxSuite at these sizes (docs/eval/settings.md#qp-solver; `cdm bench
  --only qp` times both). ProxSuite takes over if NNLS stops at its iteration cap.
`score_single` (many n_c = 1 candidates at once) always uses the closed-form batch
solver of `cdm_ros.qp.exact`.

Every call updates the (possibly shared) Kinematics to its q; updating to the same q
again costs nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import proxsuite
from scipy.optimize import nnls

from cdm_ros.constants import FRICTION_MU
from cdm_ros.qp.exact import solve_single_batch
from cdm_ros.qp.friction_cone import DEFAULT_EDGES, pyramid
from cdm_ros.qp.projection import SurfaceContacts, SurfaceProjector
from cdm_ros.robot.contact_wrench import BASE_F, BASE_T, JTS, WRENCH_DIM, wrench_matrices
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import RobotSurface, robot_surface

SOLVERS = ("auto", "proxsuite")
WARM_START_Q_RAD = 0.05
"""ProxSuite starts from the previous solution (and its proximal state) when the new
problem has the same n_c, the same links and a configuration within this (max abs,
rad) of the previous one; otherwise from the unconstrained optimum. Why: a warm start
cuts the iterations on nearby problems and raises them on unrelated ones, and
ProxSuite's explicit warm start, solve(x, y, z), did worse than either
(docs/eval/settings.md#warm-start)."""
_PARTS = np.array([JTS.start, BASE_F.start, BASE_T.start])  # np.add.reduceat offsets
_SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
_IG = proxsuite.proxqp.InitialGuess


def noise_weights(sigma: np.ndarray) -> np.ndarray:
    """W's diagonal (13,): 1/sigma^2 for per-channel noise sigma (13,) (N m, N, N m)."""
    return 1.0 / np.square(np.asarray(sigma, dtype=float))


@dataclass(slots=True)
class QPResult:
    """One solve of eq. (2) for n_c candidate contacts. Frames: base_link.

    wrench_opt: (13,) W* = sum_i A_i F_i at the optimum (N m, N, N m).
    error: ||W_hat - W*||, the paper's QP error (mixed units, as in the paper).
    jts_error (N m), base_f_error (N), base_t_error (N m): norms of its three parts.
    forces: (n_c, 3) N, the optimal contact forces.
    contacts: the contacts solved for (projected ones carry their projection distance).
    objective: the minimised ||W_hat - W*||_W^2, with the weights in use.
    status: "solved", or ProxSuite's status (e.g. "max_iter_reached").
    iterations: ProxSuite iterations (0 for the direct solvers).
    solver: "nnls", "proxsuite" or "none" (n_c = 0: W* = 0).
    """

    wrench_opt: np.ndarray
    error: float
    jts_error: float
    base_f_error: float
    base_t_error: float
    forces: np.ndarray
    contacts: SurfaceContacts
    objective: float
    status: str
    iterations: int
    solver: str


@dataclass(slots=True)
class SingleScores:
    """K single-contact solves (n_c = 1 each), arrays over the candidates, base_link.

    error, jts_error, base_f_error, base_t_error: (K,) as in QPResult; forces: (K, 3) N;
    wrench_opt: (K, 13); objective: (K,) with the weights in use.
    """

    error: np.ndarray
    jts_error: np.ndarray
    base_f_error: np.ndarray
    base_t_error: np.ndarray
    forces: np.ndarray
    wrench_opt: np.ndarray
    objective: np.ndarray


class QPChecker:
    """Solves eq. (2) for candidate contacts; holds the kinematics and the QP objects.

    kin: Kinematics to share (a new one by default).
    mu, edges: the friction pyramid. weights: default W diagonal (13,), None for the
    identity. solver: "auto" or "proxsuite" (module docstring). eps_abs: ProxSuite's
    absolute tolerance. surface: RobotSurface for projections (the shared one,
    loaded on first use). Not thread-safe.
    """

    def __init__(self, kin: Kinematics | None = None, mu: float = FRICTION_MU,
                 edges: int = DEFAULT_EDGES, weights: np.ndarray | None = None,
                 solver: str = "auto", eps_abs: float = 1e-9,
                 surface: RobotSurface | None = None) -> None:
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        self.kin = kin if kin is not None else Kinematics()
        self.mu, self.edges, self.solver, self.eps_abs = float(mu), int(edges), solver, eps_abs
        pyramid(np.array([[0.0, 0.0, 1.0]]), self.mu, self.edges)  # validates m early
        self.weights = None if weights is None else np.asarray(weights, dtype=float)
        self._surface = surface
        self._projector: SurfaceProjector | None = None
        self._qp: dict[int, proxsuite.proxqp.dense.QP] = {}  # one per n_c, warm-started
        self._last: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # per n_c: (q, links)
        self._c: dict[int, np.ndarray] = {}  # block-diagonal facet matrices, per n_c

    @property
    def surface(self) -> RobotSurface:
        if self._surface is None:
            self._surface = robot_surface()
        return self._surface

    @property
    def projector(self) -> SurfaceProjector:
        if self._projector is None:
            self._projector = SurfaceProjector(self.surface)
        return self._projector

    # ----------------------------------------------------------------- public API

    def project(self, q: np.ndarray, points_base: np.ndarray) -> SurfaceContacts:
        """Raw candidates (N, 3) m, base_link, onto the nearest link surface at q (7,)."""
        self.kin.update(q)
        pos, rot = self.kin.link_poses()
        return self.projector.project(pos, rot, points_base)

    def check(self, q: np.ndarray, w_hat: np.ndarray, points_base: np.ndarray,
              weights: np.ndarray | None = None) -> QPResult:
        """Project raw candidates (n_c, 3) m onto the surface, then `solve_contacts`."""
        return self.solve_contacts(q, w_hat, self.project(q, points_base), weights)

    def solve(self, q: np.ndarray, w_hat: np.ndarray, points_base: np.ndarray,
              link_ids: np.ndarray, normals_out: np.ndarray,
              weights: np.ndarray | None = None) -> QPResult:
        """Eq. (2) for contacts on the surface: points (n_c, 3) m, links (n_c,),
        outward unit normals (n_c, 3), at q (7,) rad, for W_hat (13,)."""
        points = np.asarray(points_base, dtype=float).reshape(-1, 3)
        contacts = SurfaceContacts(points, np.asarray(link_ids, dtype=int).reshape(-1),
                                   np.asarray(normals_out, dtype=float).reshape(-1, 3),
                                   np.zeros(len(points)))
        return self.solve_contacts(q, w_hat, contacts, weights)

    def solve_contacts(self, q: np.ndarray, w_hat: np.ndarray, contacts: SurfaceContacts,
                       weights: np.ndarray | None = None) -> QPResult:
        """Eq. (2) for SurfaceContacts at q (7,) rad, for W_hat (13,)."""
        w_hat = np.asarray(w_hat, dtype=float)
        n = len(contacts.points)
        if n == 0:  # nothing to explain it with: W* = 0
            return self._result(w_hat, np.zeros(WRENCH_DIM), np.zeros((0, 3)), contacts,
                                weights, "solved", 0, "none")
        self.kin.update(q)
        a = wrench_matrices(self.kin, contacts.links, contacts.points)  # (n, 13, 3)
        edges, facets = pyramid(-contacts.normals, self.mu, self.edges)  # (n, m, 3)
        sw = self._row_scale(weights)
        if self.solver == "auto":
            # NNLS over edge weights lambda: columns of M are A_i e_ij, W* = M lambda.
            m = (a @ np.swapaxes(edges, 1, 2)).transpose(1, 0, 2).reshape(WRENCH_DIM, -1)
            try:
                lam = nnls(m if sw is None else sw[:, None] * m,
                           w_hat if sw is None else sw * w_hat)[0]
            except RuntimeError:  # its iteration cap; ProxSuite below
                pass
            else:
                forces = (lam.reshape(n, 1, -1) @ edges)[:, 0]
                return self._result(w_hat, m @ lam, forces, contacts, weights, "solved",
                                    0, "nnls")
        a_blk = a.transpose(1, 0, 2).reshape(WRENCH_DIM, 3 * n)
        q = np.asarray(q, dtype=float)
        last = self._last.get(n)
        nearby = (last is not None and np.array_equal(last[1], contacts.links)
                  and float(np.max(np.abs(last[0] - q))) <= WARM_START_Q_RAD)
        self._last[n] = (q.copy(), contacts.links.copy())
        forces, status, iters = self._solve_proxsuite(
            a_blk if sw is None else sw[:, None] * a_blk,
            w_hat if sw is None else sw * w_hat, facets, nearby)
        return self._result(w_hat, a_blk @ forces.reshape(-1), forces, contacts, weights,
                            status, iters, "proxsuite")

    def score_single(self, q: np.ndarray, w_hat: np.ndarray, contacts: SurfaceContacts,
                     weights: np.ndarray | None = None) -> SingleScores:
        """Each of K contacts alone (n_c = 1), all at once, exact (`qp.exact`)."""
        w_hat = np.asarray(w_hat, dtype=float)
        self.kin.update(q)
        a = wrench_matrices(self.kin, contacts.links, contacts.points)  # (K, 13, 3)
        edges, facets = pyramid(-contacts.normals, self.mu, self.edges)
        sw = self._row_scale(weights)
        aw = a if sw is None else sw[:, None] * a
        bw = w_hat if sw is None else sw * w_hat
        at = np.swapaxes(aw, 1, 2)  # (K, 3, 13)
        forces = solve_single_batch(at @ aw, at @ bw, edges, facets)
        w_opt = (a @ forces[..., None])[..., 0]  # (K, 13)
        sq = np.square(w_hat - w_opt)
        w = self.weights if weights is None else np.asarray(weights, dtype=float)
        parts = np.sqrt(np.add.reduceat(sq, _PARTS, axis=1))
        return SingleScores(np.sqrt(sq.sum(axis=1)), parts[:, 0], parts[:, 1], parts[:, 2],
                            forces, w_opt, sq.sum(axis=1) if w is None else sq @ w)

    # ----------------------------------------------------------------- internals

    def _row_scale(self, weights: np.ndarray | None) -> np.ndarray | None:
        """Row scaling sqrt(W / mean(W)) (13,), or None for W = I. Scaling W does not
        move the minimiser; this keeps the QP's numbers near 1 whatever sigma's units."""
        w = self.weights if weights is None else np.asarray(weights, dtype=float)
        return None if w is None else np.sqrt(w / w.mean())

    def _new_qp(self, n: int) -> proxsuite.proxqp.dense.QP:
        qp = proxsuite.proxqp.dense.QP(3 * n, 0, self.edges * n)
        s = qp.settings
        s.eps_abs, s.eps_rel = self.eps_abs, 0.0
        s.check_duality_gap = True
        s.eps_duality_gap_abs, s.eps_duality_gap_rel = self.eps_abs, 0.0
        return qp

    def _solve_proxsuite(self, aw: np.ndarray, bw: np.ndarray, facets: np.ndarray,
                         warm: bool = True) -> tuple[np.ndarray, str, int]:
        """Forces (n, 3), status and iterations of the ProxSuite QP of this n, updated
        in place; started from the previous solution if warm, else from the
        unconstrained optimum (WARM_START_Q_RAD).

        aw (13, 3n), bw (13,): row-scaled A and W_hat; facets (n, m, 3)."""
        n, m = facets.shape[:2]
        h, g = aw.T @ aw, -(aw.T @ bw)
        c = self._c.get(n)
        if c is None:
            c = self._c[n] = np.zeros((m * n, 3 * n))
        for i in range(n):  # block diagonal: each force in its own cone
            c[m * i:m * (i + 1), 3 * i:3 * i + 3] = facets[i]
        qp = self._qp.get(n)
        # The initial-guess mode must be chosen before init/update, which prepare the
        # workspace for it: switching it between update and solve crashes ProxSuite 0.8.
        mode = (_IG.WARM_START_WITH_PREVIOUS_RESULT if warm and qp is not None
                else _IG.EQUALITY_CONSTRAINED_INITIAL_GUESS)
        if qp is None:
            qp = self._qp[n] = self._new_qp(n)
            qp.settings.initial_guess = mode
            self._init(qp, h, g, c)
        else:
            qp.settings.initial_guess = mode
            qp.update(H=h, g=g, C=c)  # same sizes: ProxSuite keeps its workspace
        qp.solve()
        iters = qp.results.info.iter
        if qp.results.info.status != _SOLVED:  # a warm start can stall: retry from cold
            qp.settings.initial_guess = _IG.EQUALITY_CONSTRAINED_INITIAL_GUESS
            self._init(qp, h, g, c)
            qp.solve()
            iters += qp.results.info.iter
        status = qp.results.info.status.name.removeprefix("PROXQP_").lower()
        return qp.results.x.reshape(n, 3).copy(), status, iters

    @staticmethod
    def _init(qp: proxsuite.proxqp.dense.QP, h: np.ndarray, g: np.ndarray, c: np.ndarray
              ) -> None:
        rows = len(c)
        # No preconditioner: the problems are well scaled (H >= I for W = I), and
        # recomputing it at each update would cost more than the solve.
        qp.init(h, g, None, None, c, np.zeros(rows), np.full(rows, np.inf),
                compute_preconditioner=False)

    def _result(self, w_hat: np.ndarray, w_opt: np.ndarray, forces: np.ndarray,
                contacts: SurfaceContacts, weights: np.ndarray | None, status: str,
                iterations: int, solver: str) -> QPResult:
        r = w_hat - w_opt
        sq = r * r
        jts, base_f, base_t = np.add.reduceat(sq, _PARTS).tolist()
        w = self.weights if weights is None else np.asarray(weights, dtype=float)
        total = jts + base_f + base_t
        objective = total if w is None else float(sq @ w)
        return QPResult(w_opt, math.sqrt(total), math.sqrt(jts), math.sqrt(base_f),
                        math.sqrt(base_t), forces, contacts, objective, status, iterations,
                        solver)
