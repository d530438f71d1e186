"""Pairs refined against two instants of the window: its oldest sample and its newest.

One instant leaves two contacts on neighbouring links a family of pairs that explain
the wrench to the noise (docs/eval/settings.md#two-instant-pairs).
The window's oldest sample, at its own joint angles, sees the same two points of their
links with the same force directions, each force scaled by its own factor (a contact
whose DOB estimate is still rising to it, a force that grows or shrinks):

    W_old = sum_i s_i A_i(q_old, r_i) F_i,    W_new = sum_i A_i(q_new, r_i) F_i,

r_i fixed on link i, F_i (base_link, N) and s_i free. Levenberg-Marquardt on every
point's tangent coordinates, forces and scales jointly (`refine_two_instants`), as
`SurfaceRefiner.refine` does for one instant; the scales and forces of a trial point
are then fitted by a few Gauss-Newton rounds of their own (bilinear: the forces are
linear given the scales, the scales given the forces).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdm_ros.inference.surface_refiner import SurfaceRefiner, past
from cdm_ros.robot.contact_wrench import wrench_matrices, wrench_point_derivative
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import to_base, to_link
from cdm_ros.robot.vec import tangent_basis

TWO_INSTANT_ITERATIONS = 6
"""Levenberg-Marquardt iterations of `refine_two_instants`."""
SCALE_STARTS = ((1.0, 1.0), (1.0, 0.3), (0.3, 1.0))
"""Starting scales (s_1, s_2) of a pair; each candidate keeps the one that fits best: the
scales and forces are bilinear, and a contact whose DOB is still rising starts far
from 1."""
SCALE_MAX = 2.0
"""A force at the oldest sample is 0 to SCALE_MAX times its newest (a contact whose DOB
estimate is still rising to it: 0 to 1; a force that varies: around 1). Unbounded, the
bilinear fit can trade a contact's newest force for an arbitrarily large old one: a
contact present only at the oldest sample, which no window of this kind holds."""
SCALE_ROUNDS = 3
"""Gauss-Newton rounds on the scales and forces of a point from each start (2 for a trial
step's point). Why 3 (and 6 iterations, 3 starts): on validation steady-dual windows
(seeds 901 / 902) 6 rounds gave the same M-RMSE for a third more time, 4 iterations
and 2 starts lost 0.03 cm on one seed (docs/eval/settings.md#two-instant-pairs)."""


@dataclass
class TwoInstantFit:
    """Candidates refined against two instants (base_link, m and N, at the newest q)."""

    points_base: np.ndarray
    """(m, n_c, 3) on the link surfaces."""
    normals_base: np.ndarray
    """(m, n_c, 3) outward unit normals."""
    forces_base: np.ndarray
    """(m, n_c, 3) N, each contact's force at the newest instant."""
    scales: np.ndarray
    """(m, n_c) each force's factor at the oldest instant."""
    cost: np.ndarray
    """(m,) sum of both instants' squared noise-weighted residuals."""


class _Instants:
    """The whitened wrench matrices of candidates at both instants (kin at q_new, and left
    there)."""

    def __init__(self, refiner: SurfaceRefiner, kin: Kinematics, q_old: np.ndarray,
                 links: np.ndarray, points: np.ndarray,
                 forces: np.ndarray | None = None, scales: np.ndarray | None = None):
        m, n_c = links.shape
        flat, p = links.ravel(), points.reshape(-1, 3)
        sigma = refiner.sigma[None, :, None]
        pos1, rot1 = kin.link_poses()
        self.a_new = (wrench_matrices(kin, flat, p) / sigma).reshape(m, n_c, 13, 3)
        if forces is not None:
            d = wrench_point_derivative(kin, flat, p, forces.reshape(-1, 3)) / sigma
            self.d_new = d.reshape(m, n_c, 13, 3)
        local = to_link(flat, p, pos1, rot1)
        with kin.at(q_old):
            pos0, rot0 = kin.link_poses()
            p_old = to_base(flat, local, pos0, rot0)
            self.a_old = (wrench_matrices(kin, flat, p_old) / sigma).reshape(m, n_c, 13, 3)
            if forces is not None:
                scaled = (scales[..., None] * forces).reshape(-1, 3)
                d = wrench_point_derivative(kin, flat, p_old, scaled) / sigma
                self.d_old = d.reshape(m, n_c, 13, 3)
                # a tangent step at q_new, seen at q_old: the link's rotation between
                self.turn = (rot0[flat] @ np.transpose(rot1[flat], (0, 2, 1))).reshape(
                    m, n_c, 3, 3)

    def fit(self, w_old: np.ndarray, w_new: np.ndarray, scales: np.ndarray, rounds: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Forces (m, n_c, 3) and scales (m, n_c) at these points, by `rounds` Gauss-Newton
        steps on both from `scales` (the forces first solved for them), each candidate
        keeping its best; and the whitened residual (m, 26). w_*: (13,) whitened."""
        m, n_c = scales.shape
        b = np.concatenate([w_old, w_new])
        new = self.a_new.transpose(0, 2, 1, 3).reshape(m, 13, 3 * n_c)

        def model(s: np.ndarray) -> np.ndarray:  # (m, 26, 3 n_c)
            old = (s[:, :, None, None] * self.a_old).transpose(0, 2, 1, 3).reshape(
                m, 13, 3 * n_c)
            return np.concatenate([old, new], axis=1)

        def solve(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # forces, residual
            at = a.transpose(0, 2, 1)
            f = np.linalg.solve(at @ a + 1e-9 * np.eye(3 * n_c), (at @ b)[..., None])
            return f[..., 0], b - (a @ f)[..., 0]

        scales = np.array(scales, dtype=float)
        a = model(scales)
        forces, resid = solve(a)
        cost = (resid**2).sum(1)
        f, s, r = forces, scales, resid
        for _ in range(rounds):
            # bilinear: the scales' columns are each contact's old wrench, A_old_i F_i
            cols = np.zeros((m, 26, n_c))
            cols[:, :13] = (self.a_old @ f.reshape(m, n_c, 3, 1))[..., 0].transpose(0, 2, 1)
            jac = np.concatenate([a, cols], axis=2)
            jt = jac.transpose(0, 2, 1)
            step = np.linalg.solve(jt @ jac + 1e-9 * np.eye(4 * n_c), (jt @ r[..., None]))
            s = np.clip(s + step[:, 3 * n_c:, 0], 0.0, SCALE_MAX)
            a = model(s)
            f, r = solve(a)  # the forces exactly for the new scales
            c = (r**2).sum(1)
            better = c < cost
            forces[better], scales[better], resid[better] = f[better], s[better], r[better]
            cost = np.where(better, c, cost)
        return forces.reshape(m, n_c, 3), scales, resid


def refine_two_instants(refiner: SurfaceRefiner, kin: Kinematics, w_old: np.ndarray,
                        q_old: np.ndarray, w_new: np.ndarray, q_new: np.ndarray,
                        link_ids: np.ndarray, points_base: np.ndarray,
                        normals_base: np.ndarray,
                        iterations: int = TWO_INSTANT_ITERATIONS,
                        deadline_s: float | None = None) -> TwoInstantFit:
    """Refine m candidates of n_c contacts (link_ids (m, n_c), points and outward normals
    (m, n_c, 3) base_link at q_new, on the surface) against the DOB estimates w_old at
    joint angles q_old (7,) rad (the window's oldest sample) and w_new (13,) at q_new
    (its newest); `kin` is put at q_new and left there. Steps are bounded as in
    `SurfaceRefiner.refine` (refiner.max_step_m per step, max_travel_m in all); no
    iteration starts after `deadline_s`. n_c is 1 or 2 (SCALE_STARTS has pairs' scales
    only for 2: a single contact starts at 1)."""
    links = np.asarray(link_ids, dtype=int)
    m, n_c = links.shape
    sigma = refiner.sigma
    b_old, b_new = np.asarray(w_old, float) / sigma, np.asarray(w_new, float) / sigma
    p = np.array(points_base, dtype=float).reshape(m, n_c, 3)
    nrm = np.array(normals_base, dtype=float).reshape(m, n_c, 3)
    start = p.copy()
    kin.update(q_new)
    inst = _Instants(refiner, kin, q_old, links, p)
    best = None
    for s0 in SCALE_STARTS if n_c == 2 else ((1.0,),):
        f, s, r = inst.fit(b_old, b_new, np.tile(np.array(s0), (m, 1)), SCALE_ROUNDS)
        c = (r**2).sum(1)
        if best is None:
            best = [f, s, r, c]
            continue
        take = c < best[3]
        for held, new in zip(best, (f, s, r, c)):
            held[take] = new[take]
    forces, scales, resid, cost = best
    pos, rot = kin.link_poses()
    damping = np.full(m, 1e-3)
    n_par = 6 * n_c  # per contact: 2 tangent coordinates, 3 force components, 1 scale
    for _ in range(iterations):
        if past(deadline_s):
            break
        inst = _Instants(refiner, kin, q_old, links, p, forces, scales)
        tangents = tangent_basis(nrm.reshape(-1, 3)).reshape(m, n_c, 2, 3)
        jac = np.zeros((m, 26, n_par))
        for c in range(n_c):
            uv, fs, sc = slice(2 * c, 2 * c + 2), slice(2 * n_c + 3 * c, 2 * n_c + 3 * c + 3), \
                5 * n_c + c
            t_new = tangents[:, c].transpose(0, 2, 1)  # (m, 3, 2)
            jac[:, :13, uv] = inst.d_old[:, c] @ (inst.turn[:, c] @ t_new)
            jac[:, 13:, uv] = inst.d_new[:, c] @ t_new
            jac[:, :13, fs] = scales[:, c, None, None] * inst.a_old[:, c]
            jac[:, 13:, fs] = inst.a_new[:, c]
            jac[:, :13, sc] = (inst.a_old[:, c] @ forces[:, c, :, None])[..., 0]
        jt = jac.transpose(0, 2, 1)
        jtj = jt @ jac
        jtr = (jt @ resid[..., None])[..., 0]
        diag = np.einsum("mii->mi", jtj)
        step = np.linalg.solve(jtj + (damping[:, None] * (diag + 1e-9))[:, :, None]
                               * np.eye(n_par), jtr[..., None])[..., 0]
        move = (step[:, :2 * n_c].reshape(m, n_c, 1, 2) @ tangents)[:, :, 0]
        norm = np.linalg.norm(move, axis=2, keepdims=True)
        move *= np.minimum(1.0, refiner.max_step_m / np.maximum(norm, 1e-12))
        travel = p + move - start
        dist = np.linalg.norm(travel, axis=2, keepdims=True)
        trial = start + travel * np.minimum(1.0, refiner.max_travel_m / np.maximum(dist, 1e-12))
        trial, trial_n = refiner.project(links.ravel(), trial.reshape(-1, 3), pos, rot)
        trial, trial_n = trial.reshape(m, n_c, 3), trial_n.reshape(m, n_c, 3)
        f_t, s_t, r_t = _Instants(refiner, kin, q_old, links, trial).fit(
            b_old, b_new, np.clip(scales + step[:, 5 * n_c:], 0.0, SCALE_MAX), 2)
        c_t = (r_t**2).sum(1)
        better = c_t < cost
        p[better], nrm[better] = trial[better], trial_n[better]
        forces[better], scales[better], resid[better] = f_t[better], s_t[better], r_t[better]
        cost = np.where(better, c_t, cost)
        damping = np.where(better, damping * 0.3, damping * 10.0)
    return TwoInstantFit(p, nrm, forces, scales, cost)
