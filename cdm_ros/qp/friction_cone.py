"""Polyhedral friction cone of a point contact, as the QP of eq. (2) uses it.

A contact pushes: its force F (N, base_link) lies in the Coulomb cone around the inward
normal n (unit, into the link: minus the outward surface normal), half-angle atan(mu).
The QP approximates that cone by the inscribed pyramid with m >= 8 edges

    e_j = n + mu (cos phi_j t1 + sin phi_j t2),   phi_j = 2 pi j / m,   j = 0..m-1,

with [n, t1, t2] the contact frame of `contact_frame`. The pyramid's rotation about n
is arbitrary; every solver here uses this one. Inscribed: every force the QP accepts
is physically possible; a true force in the sliver between the pyramid and the real
cone (tangential ratio between mu cos(pi/m) and mu) is replaced by the nearest pyramid
force, a change of at most mu (1 - cos(pi/m)) times the normal force: 3.8 % for m = 8
and mu = 0.5, 1 % for m = 16.

Two equal descriptions of the pyramid: generators, F = sum_j lambda_j e_j, lambda >= 0
(m variables per contact), or facets, C F >= 0, one row per pair of adjacent edges,

    c_j ~ mu cos(pi/m) n - (cos phibar_j t1 + sin phibar_j t2),  phibar_j = phi_j + pi/m

(the plane through e_j and e_j+1; c_j . n > 0). The ProxSuite QP uses the facets: 3
variables per contact instead of m, and a positive definite Hessian (A_i contains I_3,
so A^T A >= I: the optimal force is unique, and warm-starting from it is meaningful),
so its KKT systems have 3 n_c + (active facets) rows instead of m n_c + ... . The exact
solvers use the generators: NNLS over lambda, and the closed-form single-contact
solver (`cdm_ros.qp.exact`), whose faces are spanned by one or two adjacent edges.

Both are linear in the contact frame B = [n; t1; t2] (3 x 3): E = L_e B and C = L_c B
with fixed (m, 3) coefficient matrices, which is how they are computed.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from cdm_ros.constants import FRICTION_MU

DEFAULT_EDGES = 8
"""m: number of pyramid edges."""

_LOOP_MAX = 4
"""Up to this many normals, `contact_frame` loops in Python floats (less overhead)."""


def contact_frame(inward: np.ndarray) -> np.ndarray:
    """Orthonormal frames B (N, 3, 3), rows [n, t1, t2], right-handed, for unit inward
    normals n (N, 3).

    Duff et al. (2017), "Building an orthonormal basis, revisited": branch-free and
    exact for any unit n; continuous except where n_z changes sign.
    """
    n = np.asarray(inward, dtype=float).reshape(-1, 3)
    if len(n) <= _LOOP_MAX:
        frames = []
        for x, y, z in n.tolist():
            s = 1.0 if z >= 0.0 else -1.0
            a = -1.0 / (s + z)
            b = x * y * a
            frames.append([[x, y, z], [1.0 + s * x * x * a, s * b, -s * x],
                           [b, s + y * y * a, -y]])
        return np.array(frames).reshape(-1, 3, 3)
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    s = np.where(z >= 0.0, 1.0, -1.0)
    a = -1.0 / (s + z)
    b = x * y * a
    out = np.empty((len(n), 3, 3))
    out[:, 0] = n
    out[:, 1, 0], out[:, 1, 1], out[:, 1, 2] = 1.0 + s * x * x * a, s * b, -s * x
    out[:, 2, 0], out[:, 2, 1], out[:, 2, 2] = b, s + y * y * a, -y
    return out


@lru_cache(maxsize=8)
def _coefficients(mu: float, m: int) -> tuple[np.ndarray, np.ndarray]:
    """L_e, L_c (m, 3): edges E = L_e B and unit facet rows C = L_c B."""
    if m < 8:
        raise ValueError(f"the friction pyramid needs m >= 8 edges, got {m}")
    phi = 2.0 * np.pi * np.arange(m) / m
    mid = phi + np.pi / m
    k = mu * np.cos(np.pi / m)
    edges = np.column_stack([np.ones(m), mu * np.cos(phi), mu * np.sin(phi)])
    facets = np.column_stack([np.full(m, k), -np.cos(mid), -np.sin(mid)]) / np.hypot(1.0, k)
    edges.setflags(write=False)
    facets.setflags(write=False)
    return edges, facets


def pyramid(inward: np.ndarray, mu: float = FRICTION_MU, m: int = DEFAULT_EDGES
            ) -> tuple[np.ndarray, np.ndarray]:
    """Edges and facets of the pyramids around unit inward normals (N, 3).

    Returns generators E (N, m, 3), counter-clockwise about n and not normalised
    (e_j . n = 1, so lambda_j is the normal force in N carried by edge j); and unit
    facet rows C (N, m, 3), row j the plane through e_j and e_j+1 (mod m): F is in the
    pyramid iff C F >= 0, and C F is then its distance (N) to each facet plane.
    """
    le, lc = _coefficients(float(mu), int(m))
    frame = contact_frame(inward)
    return le @ frame, lc @ frame


def cone_facets(inward: np.ndarray, mu: float = FRICTION_MU, m: int = DEFAULT_EDGES
                ) -> np.ndarray:
    """Unit facet rows C (N, m, 3) of `pyramid`."""
    return pyramid(inward, mu, m)[1]


def in_cone(forces: np.ndarray, inward: np.ndarray, mu: float = FRICTION_MU,
            m: int = DEFAULT_EDGES, tol: float = 1e-9) -> np.ndarray:
    """(N,) bool: forces (N, 3) N within tol N of the inside of every facet."""
    c = cone_facets(inward, mu, m)
    f = np.asarray(forces, dtype=float).reshape(-1, 3)
    return np.all((c @ f[:, :, None])[..., 0] >= -tol, axis=1)
