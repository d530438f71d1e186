"""Exact single-contact QP, vectorised over many candidates: the fast path of eq. (2).

For one contact the QP is  min_F ||b - A F||^2  s.t. F in the pyramid P (edges e_j),
with H = A^T A positive definite (A holds I_3). Its unique minimiser lies in the
relative interior of one face of P, and is there the minimiser over that face's
linear span. The faces of a 3-D pyramid are its interior (span R^3), the m facets
(span{e_j, e_j+1}), the m edges (span{e_j}) and the apex {0}. So: solve the 2 + 2m
small unconstrained problems on those spans (closed form, no iteration), keep the
ones whose solution lies in P, take the lowest objective. Every kept candidate is
feasible, so none is below the optimum, and the optimum's own face yields it: exact
to rounding whatever the active set, with a fixed amount of array work and no Python
loop over candidates or iterations.

Feasibility tests are exact comparisons with 0: where rounding puts a boundary
optimum just outside its face's test, the next lower-dimensional face (which contains
it) passes with the same objective.

Objective: at a span's minimiser F, F^T H F = g^T F (g = A^T b), so
||b - A F||^2 = b^T b - g^T F: the best candidate is the feasible one with the
largest g^T F (the apex has 0).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


@lru_cache(maxsize=8)
def _indices(m: int) -> tuple[np.ndarray, np.ndarray]:
    """0..m-1 and (j + 1) mod m (cached: np.roll alone costs several us)."""
    return np.arange(m), (np.arange(m) + 1) % m


def solve_single_batch(hessian: np.ndarray, gradient: np.ndarray, edges: np.ndarray,
                       facets: np.ndarray) -> np.ndarray:
    """Minimisers F (K, 3) of  F^T H F - 2 g^T F  over K pyramids at once.

    hessian: (K, 3, 3) positive definite H = A^T W A; gradient: (K, 3) g = A^T W b;
    edges: (K, m, 3) pyramid edges in order about the axis; facets: (K, m, 3) their
    facet rows (inside iff facets @ F >= 0); both from `friction_cone.pyramid`. F has
    the units of the force variables (N for eq. (2)).
    """
    k, m, _ = edges.shape
    idx, nxt = _indices(m)
    rows = np.arange(k)[:, None]

    # Generator Gram matrix in the H metric, and the gradient along each edge.
    q = (edges @ hessian) @ np.swapaxes(edges, 1, 2)  # (K, m, m): e_i . H e_j
    d = q[:, idx, idx]  # e_j . H e_j
    o = q[:, idx, nxt]  # e_j . H e_j+1
    eg = (edges @ gradient[:, :, None])[..., 0]  # (K, m): e_j . g
    d1, eg1 = d[:, nxt], eg[:, nxt]

    # Edges: F = s e_j, s = e_j.g / e_j.H e_j >= 0. Facets: F = a e_j + c e_j+1, the
    # 2x2 Gram solve, feasible iff a, c >= 0.
    s = eg / d
    det = d * d1 - o * o
    a = (d1 * eg - o * eg1) / det
    c = (d * eg1 - o * eg) / det
    # Interior: F = H^-1 g, feasible iff inside every facet.
    f_int = np.linalg.solve(hessian, gradient[:, :, None])  # (K, 3, 1)
    inside = ((facets @ f_int)[..., 0] >= 0.0).all(axis=1)

    # Gains g^T F, -inf where infeasible: [interior, m facets, m edges, apex].
    gains = np.concatenate([
        np.where(inside, (gradient[:, None, :] @ f_int)[:, 0, 0], -np.inf)[:, None],
        np.where(np.minimum(a, c) >= 0.0, a * eg + c * eg1, -np.inf),
        np.where(s >= 0.0, s * eg, -np.inf),
        np.zeros((k, 1))], axis=1)
    best = np.argmax(gains, axis=1)[:, None]  # (K, 1)

    # Edge weights lambda (K, m) of the chosen face (zero for interior and apex).
    j = (best - 1) % m
    is_facet, is_edge = (best >= 1) & (best <= m), (best > m) & (best <= 2 * m)
    lam = np.zeros((k, m))
    lam[rows, j] = np.where(is_facet, a[rows, j], 0.0)
    lam[rows, nxt[j]] = np.where(is_facet, c[rows, j], 0.0)
    lam[rows, j] += np.where(is_edge, s[rows, j], 0.0)  # j = best - 1 - m (mod m) too
    forces = (lam[:, None, :] @ edges)[:, 0]
    return np.where(best == 0, f_int[..., 0], forces)
