"""Eq. (2) with two contacts, one of them fixed, for many candidates at once, exact.

`pair_qp` solves min ||W_hat - A1 F1 - A2 F2||^2_W over F1, F2 in their friction pyramids
for K candidate second contacts against one fixed first contact, by the faces of the
fixed contact's pyramid (see its docstring). The particle filter baseline scores its
pairs with it; the refinement's cone ranking uses the same friction-cone model.
"""

from __future__ import annotations

import numpy as np

from cdm_ros.qp.exact import solve_single_batch
from cdm_ros.qp.friction_cone import pyramid
from cdm_ros.qp.projection import SurfaceContacts
from cdm_ros.robot.contact_wrench import wrench_matrices
from cdm_ros.robot.kinematics import Kinematics

PAIR_ROUNDS = 4
"""Active-set rounds of the exact batched n_c = 2 QP (`pair_qp`) before the rows left
get the full enumeration of the fixed contact's pyramid faces (exact either way; the
rounds only save time)."""


def _face_bases(faces: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bases (N, 3, 3) of the spans of pyramid faces (N,) of one pyramid with edges
    (m, 3), unused columns zero, and the mask (N, 3) of the used ones. Numbering: 0 the
    interior (R^3), 1..m facet j = face - 1 (e_j, e_j+1), m+1..2m edge j = face - 1 - m
    (e_j), 2m+1 the apex (no column)."""
    m = len(edges)
    faces = np.asarray(faces, dtype=int)
    basis = np.zeros((len(faces), 3, 3))
    used = np.zeros((len(faces), 3), dtype=bool)
    interior = faces == 0
    basis[interior], used[interior] = np.eye(3), True
    facet = (faces >= 1) & (faces <= m)
    j = faces[facet] - 1
    basis[facet, :, 0], basis[facet, :, 1] = edges[j], edges[(j + 1) % m]
    used[facet, :2] = True
    edge = (faces > m) & (faces <= 2 * m)
    basis[edge, :, 0], used[edge, 0] = edges[faces[edge] - 1 - m], True
    return basis, used


def _face_of(forces: np.ndarray, facets: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Face index (N,) (`_face_basis` numbering) holding each force (N, 3) of one
    pyramid with facet rows (m, 3): a guess for the active set, exact or not."""
    m = len(facets)
    scale = np.linalg.norm(forces, axis=1)
    active = (forces @ facets.T) <= tol * np.maximum(scale, 1e-300)[:, None]  # (N, m)
    count = active.sum(axis=1)
    first = np.argmax(active, axis=1)
    # Two active facets are j-1 and j about edge j (or m-1 and 0 about edge 0).
    edge = np.where(active[:, 0] & active[:, m - 1], 0, first + 1)
    face = np.where(count == 1, 1 + first, 0)
    face = np.where(count == 2, 1 + m + edge % m, face)
    return np.where(scale <= 1e-12, 2 * m + 1, face)


SCHUR_RIDGE = 1e-15
"""Relative ridge on the pair QP's Schur complement (times its trace): enough to keep a
candidate at the fixed contact's point (A2 = A1, singular) solvable; 1e-12 moved the
objective of a well-posed but ill-conditioned pair (cond(A) ~ 1e4) by 7e-7 relative."""


def pair_qp(kin: Kinematics, w_hat: np.ndarray, fixed: SurfaceContacts, candidates: SurfaceContacts,
            weights: np.ndarray, mu: float, n_edges: int, fixed_force: np.ndarray | None = None,
            max_rounds: int = PAIR_ROUNDS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (2) with n_c = 2 for K pairs (fixed contact, candidate k), exact, all at once.

    kin: Kinematics at q; fixed: one contact, candidates: K contacts (base_link);
    weights: W's diagonal (13,); mu, n_edges: the checker's pyramid. fixed_force (3,) N:
    where the fixed contact's force probably is (its face seeds the active set).
    Returns the weighted objectives ||W_hat - W*||^2_W (K,), the candidates' forces
    (K, 3) N and the fixed contact's forces (K, 3) N.

    Exact by faces of the fixed contact's pyramid P1. If the optimum has F1 in the
    relative interior of face phi of P1, it is also the optimum of the relaxed problem
    F1 in span(phi), F2 in P2 (the KKT conditions agree): eliminating F1 (a Schur
    complement, the same for all rows sharing phi) leaves a single-contact QP in F2,
    solved exactly by `solve_single_batch`. A row's solution is accepted when F1 is in
    P1 and no F1' in P1 does better with F2 held (one more exact single solve): block-
    wise optimal is optimal for a convex objective over a product of cones. Rows that
    fail retry with the face of that better F1' (an active-set step); after
    `max_rounds` the rest get all 2m + 2 faces, the best feasible one kept.
    """
    sw = np.sqrt(weights / weights.mean())  # row scaling: the checker's conditioning
    a1 = sw[:, None] * wrench_matrices(kin, fixed.links, fixed.points)[0]  # (13, 3)
    a2 = sw[None, :, None] * wrench_matrices(kin, candidates.links, candidates.points)
    b = sw * np.asarray(w_hat, dtype=float)
    k = len(candidates.points)
    e2, c2 = pyramid(-candidates.normals, mu, n_edges)
    e1, c1 = (x[0] for x in pyramid(-fixed.normals, mu, n_edges))
    a2t = np.swapaxes(a2, 1, 2)
    h22, h21 = a2t @ a2, a2t @ a1  # (K, 3, 3)
    h11, g1, g2 = a1.T @ a1, a1.T @ b, a2t @ b
    objective, f1, f2 = np.full(k, np.inf), np.zeros((k, 3)), np.zeros((k, 3))

    def relaxed(rows: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, ...]:
        """F1 in span(faces[i]), F2 in P2, for rows (n,): (F1, F2, objective, F1 in P1).
        One batch whatever the faces: unused basis columns are zero and get a unit
        pivot, so their coefficients come out zero."""
        basis, used = _face_bases(faces, e1)  # (n, 3, 3), (n, 3)
        bt = np.swapaxes(basis, 1, 2)
        sinv = np.linalg.inv(bt @ h11 @ basis + np.eye(3) * ~used[:, :, None])
        mix = h21[rows] @ basis  # (n, 3, 3): H21 B
        bg = (bt @ g1)  # (n, 3): B^T g1
        h22r = h22[rows] - mix @ sinv @ np.swapaxes(mix, 1, 2)
        # A candidate at the fixed contact's point (A2 = A1) makes the Schur complement
        # singular: a tiny relative ridge keeps the solve defined (SCHUR_RIDGE).
        ridge = SCHUR_RIDGE * np.trace(h22[rows], axis1=1, axis2=2)
        h22r = h22r + np.eye(3) * ridge[:, None, None]
        g2r = g2[rows] - (mix @ (sinv @ bg[..., None]))[..., 0]
        x2 = solve_single_batch(h22r, g2r, e2[rows], c2[rows])
        coef = (sinv @ (bg - (np.swapaxes(mix, 1, 2) @ x2[..., None])[..., 0])[..., None])
        x1 = (basis @ coef)[..., 0]
        r = b[None] - x1 @ a1.T - (a2[rows] @ x2[..., None])[..., 0]
        feasible = np.all(x1 @ c1.T >= -1e-9 * np.maximum(
            np.linalg.norm(x1, axis=1), 1.0)[:, None], axis=1)
        return x1, x2, np.sum(r * r, axis=1), feasible

    face = np.full(k, 0 if fixed_force is None else
                   int(_face_of(np.asarray(fixed_force, float)[None], c1)[0]))
    todo = np.arange(k)
    for _ in range(max(int(max_rounds), 1)):
        if len(todo) == 0:
            break
        x1, x2, obj, feasible = relaxed(todo, face)
        # The best F1 with F2 held: (x1, x2) is optimal iff that does not beat x1.
        n = len(todo)
        g = g1[None] - (np.swapaxes(h21[todo], 1, 2) @ x2[..., None])[..., 0]
        y1 = solve_single_batch(np.broadcast_to(h11, (n, 3, 3)), g,
                                np.broadcast_to(e1, (n, *e1.shape)),
                                np.broadcast_to(c1, (n, *c1.shape)))
        ry = b[None] - y1 @ a1.T - (a2[todo] @ x2[..., None])[..., 0]
        obj_y = np.sum(ry * ry, axis=1)
        done = feasible & (obj <= obj_y + 1e-12 * (1.0 + obj_y))
        objective[todo[done]], f1[todo[done]], f2[todo[done]] = obj[done], x1[done], x2[done]
        todo, face = todo[~done], _face_of(y1[~done], c1)  # retry on y1's face
    if len(todo):  # full enumeration of P1's faces for the rest: exact
        n_faces = 2 * len(e1) + 2
        x1, x2, obj, feasible = relaxed(np.repeat(todo, n_faces),
                                        np.tile(np.arange(n_faces), len(todo)))
        obj = np.where(feasible, obj, np.inf).reshape(len(todo), n_faces)
        pick = np.argmin(obj, axis=1) + n_faces * np.arange(len(todo))
        objective[todo], f1[todo], f2[todo] = obj.reshape(-1)[pick], x1[pick], x2[pick]
    return objective * weights.mean(), f2, f1
