"""Physics refinement of CDM samples: slide each along its link's surface to a local
minimum of the noise-weighted residual of eq. (1) (beyond the paper).

For candidates r (n_c = 1 or 2 contacts each), minimise over the points and forces
    E(r, F) = || Sigma^(-1/2) (W_hat - sum_i A_i(r_i) F_i) ||^2,
Sigma the sensor-noise model (`SensorNoise.sigma_wrench`). Levenberg-Marquardt on the
tangent-plane coordinates of every point and the forces jointly (2 + 3 unknowns per
contact), with analytic derivatives (`wrench_point_derivative`), vectorised over all
candidates. After each step a point is put back on the surface of ITS link (closest
point among the nearest faces of that link's mesh), so it never leaves the surface or
changes link; a step is at most `max_step_m` and a point never travels more than
`max_travel_m` from where it started, so it cannot jump across the robot. Candidates
are refined independently: samples that start in different basins end in different
minima (multi-modality is kept). Forces here are unconstrained least squares; the
friction-cone QP of the checker gives the final forces.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from cdm_ros.robot.contact_wrench import wrench_matrices, wrench_point_derivative
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import RobotSurface, robot_surface
from cdm_ros.robot.vec import solve3, tangent_basis
from cdm_ros.sensor_noise import DEFAULT_NOISE, SensorNoise


@dataclass
class Refined:
    """Refined candidates: m candidates of n_c contacts each, base_link."""

    points_base: np.ndarray
    """(m, n_c, 3) m, on the link surfaces."""
    link_ids: np.ndarray
    """(m, n_c)"""
    normals_base: np.ndarray
    """(m, n_c, 3) outward unit normals."""
    forces_base: np.ndarray
    """(m, n_c, 3) N, least-squares forces at the refined points."""
    residual: np.ndarray
    """(m,) sqrt(E): noise-weighted residual norm (dimensionless; ~sqrt(13) = pure noise)."""
    travel_m: np.ndarray
    """(m, n_c) distance each point moved."""
    force_prior_cost: np.ndarray | None = None
    """(m,) the force prior's term of the cost (`ForcePrior`), None without one."""
    iterations: int = 0
    """Levenberg-Marquardt iterations run (fewer than planned when a deadline stopped
    them: the points are then where the last accepted step left them)."""


@dataclass(frozen=True)
class ForcePrior:
    """A Gaussian prior on the contact forces, per candidate and contact (base_link).

    mean_n: (m, n_c, 3) N, the forces expected (e.g. a contact's force remembered from
    the single-contact phase); inv_var: (m, n_c) 1/N^2 per force component, 0 where a
    contact has no prior.
    """

    mean_n: np.ndarray
    inv_var: np.ndarray

    def cost(self, forces: np.ndarray) -> np.ndarray:
        """(m,) sum of inv_var * |F - mean|^2 over the contacts; forces (m, n_c, 3) N."""
        return (((forces - self.mean_n) ** 2).sum(2) * self.inv_var).sum(1)


def past(deadline_s: float | None) -> bool:
    """Whether a `time.perf_counter()` deadline (None: none) has passed."""
    return deadline_s is not None and time.perf_counter() >= deadline_s


class GridFit(NamedTuple):
    """`SurfaceRefiner.grid_costs`: cost (F, N), forces f1, f2 (F, N, 3) N, base_link."""

    cost: np.ndarray
    f1: np.ndarray
    f2: np.ndarray


class SurfaceRefiner:
    """Levenberg-Marquardt along the link surfaces, vectorised over candidates.

    iterations: 4 by default: a fifth gave the same accuracy for more time
    (docs/eval/settings.md#refiner-iterations).
    """

    def __init__(self, surface: RobotSurface | None = None,
                 noise: SensorNoise = DEFAULT_NOISE, iterations: int = 4,
                 max_step_m: float = 0.01, max_travel_m: float = 0.05,
                 faces_searched: int = 8) -> None:
        self.surface = surface or robot_surface()
        self.sigma = noise.sigma_wrench()
        self.iterations = iterations
        self.max_step_m, self.max_travel_m = max_step_m, max_travel_m
        self.faces_searched = faces_searched

    # --- geometry -----------------------------------------------------------------
    def project(self, link_ids: np.ndarray, points_base: np.ndarray, pos: np.ndarray,
                rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (N, 3) onto their own links' surfaces: projected points, normals."""
        return self.surface.closest_near_base(link_ids, points_base, pos, rot,
                                              self.faces_searched)

    # --- the least-squares problem ------------------------------------------------------
    def solve_forces(self, kin: Kinematics, w_hat: np.ndarray, links: np.ndarray,
                     points: np.ndarray, force_prior: ForcePrior | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Whitened A (m, 13, 3 n_c), LS forces (m, n_c, 3) N, residual vectors (m, 13)
        of the data alone; with `force_prior`, the forces minimise data + prior."""
        m, n_c = links.shape
        a = wrench_matrices(kin, links.ravel(), points.reshape(-1, 3))  # (m n_c, 13, 3)
        a = a.reshape(m, n_c, 13, 3).transpose(0, 2, 1, 3).reshape(m, 13, 3 * n_c)
        a_w = a / self.sigma[None, :, None]
        b_w = w_hat / self.sigma
        normal = np.einsum("mki,mkj->mij", a_w, a_w) + 1e-9 * np.eye(3 * n_c)
        rhs = np.einsum("mki,k->mi", a_w, b_w)
        if force_prior is not None:
            lam = np.repeat(force_prior.inv_var, 3, axis=1)  # (m, 3 n_c)
            normal = normal + lam[:, :, None] * np.eye(3 * n_c)
            rhs = rhs + lam * force_prior.mean_n.reshape(m, 3 * n_c)
        forces = np.linalg.solve(normal, rhs[..., None])[..., 0]
        resid = b_w - np.einsum("mki,mi->mk", a_w, forces)
        return a_w, forces.reshape(m, n_c, 3), resid

    def grid_costs(self, kin: Kinematics, w_hat: np.ndarray, links: np.ndarray,
                   points: np.ndarray, firsts: np.ndarray) -> GridFit:
        """Noise-weighted squared LS residual (F, N) of w_hat (13,) explained by the pair
        of contacts (firsts[f], n), for every n of N points (N, 3) base_link on links
        (N,), with unconstrained forces (as `solve_forces` with n_c = 2, to rounding),
        and those forces (F, N, 3) N, base_link, of contact 1 and of contact 2.

        Each point's A (13, 3) is built once and the pairs are a grid, so every product
        is one broadcast matmul over (F, N): the second force comes from the 3 x 3 Schur
        complement of the first point's Gram block, the first force from it, and the
        residual from both (not from the normal equations, which lose it to
        cancellation when it is small)."""
        a_w = wrench_matrices(kin, links, points) / self.sigma[None, :, None]  # (N, 13, 3)
        b_w = w_hat / self.sigma
        a_t = a_w.transpose(0, 2, 1)  # (N, 3, 13)
        gram = a_t @ a_w  # (N, 3, 3)
        rhs = a_t @ b_w  # (N, 3)
        a1, a1_t = a_w[firsts], a_t[firsts]  # (F, 13, 3), (F, 3, 13)
        n_f, n = len(firsts), len(points)
        # A1^T A2 for every pair: one (3F x 13) @ (13 x 3N) product
        cross = (a1_t.reshape(3 * n_f, 13) @ a_w.transpose(1, 0, 2).reshape(13, 3 * n))
        cross = cross.reshape(n_f, 3, n, 3).transpose(0, 2, 1, 3)  # (F, N, 3, 3)
        g1_inv = np.linalg.inv(gram[firsts] + 1e-9 * np.eye(3))[:, None]  # (F, 1, 3, 3)
        x = g1_inv @ cross
        cross_t = cross.transpose(0, 1, 3, 2)
        schur = gram[None] - cross_t @ x + 1e-9 * np.eye(3)
        y = (g1_inv[:, 0] @ rhs[firsts][..., None])[:, None]  # (F, 1, 3, 1)
        f2 = solve3(schur, (rhs[None, :, :, None] - cross_t @ y)[..., 0])  # (F, N, 3)
        f1 = (y - x @ f2[..., None])[..., 0]  # (F, N, 3)
        resid = (b_w[None, :, None] - a1 @ f1.transpose(0, 2, 1)  # (F, 13, N)
                 - (a_w @ f2.transpose(1, 2, 0)).transpose(2, 1, 0))
        return GridFit(np.einsum("fkn,fkn->fn", resid, resid), f1, f2)

    def refine(self, kin: Kinematics, w_hat: np.ndarray, link_ids: np.ndarray,
               points_base: np.ndarray, prior_m: float | np.ndarray | None = None,
               normals_base: np.ndarray | None = None,
               deadline_s: float | None = None,
               force_prior: ForcePrior | None = None) -> Refined:
        """Refine m candidates of n_c contacts: link_ids (m, n_c), points (m, n_c, 3)
        base_link (off-surface points are first projected onto their link, unless their
        outward normals (m, n_c, 3) are given: then they are taken as on the surface);
        `kin` must be at the observation's q; w_hat (13,) the DOB estimate.

        prior_m: optional Gaussian prior (std, m: one for all contacts, or (n_c,) one per
        contact, inf for none) keeping each point near its start. Two contacts are often
        not identifiable from these sensors (the base wrench is shared and the joints
        proximal to both contacts repeat it, so only the joints between the two links add
        information): along such directions the data is flat and the prior keeps the
        points where CDM (or the history) put them instead of letting them wander to
        another exact solution.

        deadline_s: a `time.perf_counter()` instant; no iteration starts after it (the
        refinement is anytime: every iteration only lowers each candidate's cost, so it
        returns the best found so far; `Refined.iterations` says how many ran).

        force_prior: optional prior on the forces (`ForcePrior`): a contact whose force
        is known from history pins the pair's forces, so the rest of the wrench is the
        other contact's, a nearly single-contact problem."""
        links = np.asarray(link_ids, dtype=int)
        m, n_c = links.shape
        pos, rot = kin.link_poses()
        flat_links = links.ravel()
        p = np.array(points_base, dtype=float).reshape(-1, 3)
        if normals_base is None:
            p, nrm = self.project(flat_links, p, pos, rot)
        else:
            nrm = np.array(normals_base, dtype=float).reshape(-1, 3)
        start = p.copy()
        a_w, forces, resid = self.solve_forces(kin, w_hat, links, p.reshape(m, n_c, 3),
                                               force_prior)
        inv_var = np.zeros(n_c) if prior_m is None else np.broadcast_to(
            1.0 / np.asarray(prior_m, dtype=float) ** 2, (n_c,))
        inv_var_uv = np.repeat(inv_var, 2)  # per tangent coordinate, contact-major

        def prior_cost(points: np.ndarray) -> np.ndarray:
            return ((points - start) ** 2).sum(1).reshape(m, n_c) @ inv_var

        def force_cost(f: np.ndarray) -> np.ndarray:
            return 0.0 if force_prior is None else force_prior.cost(f)

        if force_prior is not None:  # its Gauss-Newton terms on the forces, per component
            lam = np.repeat(force_prior.inv_var, 3, axis=1)  # (m, 3 n_c)
            lam_jtj = lam[:, :, None] * np.eye(3 * n_c)
            lam_mean = lam * force_prior.mean_n.reshape(m, 3 * n_c)

        cost = (resid**2).sum(1) + prior_cost(p) + force_cost(forces)
        damping = np.full(m, 1e-3)
        done = 0
        for _ in range(self.iterations):
            if past(deadline_s):
                break
            done += 1
            tangents = tangent_basis(nrm)  # (m n_c, 2, 3)
            d = wrench_point_derivative(kin, flat_links, p, forces.reshape(-1, 3))
            d_t = np.einsum("nkj,nij->nki", d, tangents) / self.sigma[None, :, None]
            d_t = d_t.reshape(m, n_c, 13, 2).transpose(0, 2, 1, 3).reshape(m, 13, 2 * n_c)
            jac = np.concatenate([d_t, a_w], axis=2)  # (m, 13, 5 n_c): d(model)/d(uv, F)
            jtj = np.einsum("mki,mkj->mij", jac, jac)
            jtr = np.einsum("mki,mk->mi", jac, resid)
            if inv_var.any():  # the prior's Gauss-Newton terms on the tangent coordinates
                uv = slice(0, 2 * n_c)
                jtj[:, uv, uv] += np.diag(inv_var_uv)
                pull = np.einsum("nij,nj->ni", tangents, start - p).reshape(m, 2 * n_c)
                jtr[:, uv] += inv_var_uv * pull
            if force_prior is not None:  # and the force prior's, on the forces
                fs = slice(2 * n_c, 5 * n_c)
                jtj[:, fs, fs] += lam_jtj
                jtr[:, fs] += lam_mean - lam * forces.reshape(m, 3 * n_c)
            diag = np.einsum("mii->mi", jtj)
            step = np.linalg.solve(jtj + (damping[:, None] * (diag + 1e-9))[:, :, None]
                                   * np.eye(5 * n_c), jtr[..., None])[..., 0]
            duv = step[:, : 2 * n_c].reshape(m * n_c, 2)
            move = np.einsum("ni,nij->nj", duv, tangents)
            norm = np.linalg.norm(move, axis=1, keepdims=True)
            move *= np.minimum(1.0, self.max_step_m / np.maximum(norm, 1e-12))
            trial = p + move
            travel = trial - start
            dist = np.linalg.norm(travel, axis=1, keepdims=True)
            trial = start + travel * np.minimum(1.0, self.max_travel_m / np.maximum(dist, 1e-12))
            trial, trial_n = self.project(flat_links, trial, pos, rot)
            a_t, f_t, r_t = self.solve_forces(kin, w_hat, links, trial.reshape(m, n_c, 3),
                                              force_prior)
            c_t = (r_t**2).sum(1) + prior_cost(trial) + force_cost(f_t)
            better = c_t < cost
            acc = np.repeat(better, n_c)
            p[acc], nrm[acc] = trial[acc], trial_n[acc]
            a_w[better], forces[better], resid[better] = a_t[better], f_t[better], r_t[better]
            cost = np.where(better, c_t, cost)
            damping = np.where(better, damping * 0.3, damping * 10.0)
        residual = np.sqrt((resid**2).sum(1))
        return Refined(p.reshape(m, n_c, 3), links, nrm.reshape(m, n_c, 3), forces, residual,
                       np.linalg.norm(p - start, axis=1).reshape(m, n_c),
                       None if force_prior is None else force_prior.cost(forces), done)
