"""Exact mesh geometry (cdm_ros.robot.mesh_geometry) against known answers.

Meshes are built here: an axis-aligned box (12 triangles, analytic SDF), a subdivided
icosahedron (convex: exact inside distance and sign from its face planes), an L-shaped
prism (analytic distances around its concave edge) and a parametric torus (compared with
trimesh's point-triangle closest points and an independent winding-number sign).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh

from cdm_ros.robot.mesh_distance import MeshDistance, NearSurfaces
from cdm_ros.robot.mesh_geometry import (
    TriangleMesh,
    face_areas,
    face_normals,
    is_watertight,
    load_obj,
    sample_surface,
    save_obj,
    surface_area,
    volume,
)

# --------------------------------------------------------------------------------------
# mesh builders and analytic references
# --------------------------------------------------------------------------------------

BOX_LO = np.array([0.1, -0.15, 0.02])
BOX_HI = np.array([0.3, -0.05, 0.08])


def box_mesh(lo: np.ndarray = BOX_LO, hi: np.ndarray = BOX_HI) -> TriangleMesh:
    """12-triangle box; faces 2i, 2i + 1 form box side i: -z, +z, -y, +y, -x, +x."""
    corners = np.array([[(hi if (i >> k) & 1 else lo)[k] for k in range(3)] for i in range(8)])
    # corner index bits: x = 1, y = 2, z = 4; quads counter-clockwise seen from outside
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    faces = [tri for a, b, c, d in quads for tri in ((a, b, c), (a, c, d))]
    return TriangleMesh(corners, np.array(faces))


BOX_SIDE_NORMALS = np.array([[0, 0, -1], [0, 0, 1], [0, -1, 0], [0, 1, 0], [-1, 0, 0], [1, 0, 0]],
                            dtype=float)


def box_sdf(p: np.ndarray, lo: np.ndarray = BOX_LO, hi: np.ndarray = BOX_HI) -> np.ndarray:
    q = np.abs(p - 0.5 * (lo + hi)) - 0.5 * (hi - lo)
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def box_closest(p: np.ndarray, lo: np.ndarray = BOX_LO, hi: np.ndarray = BOX_HI) -> np.ndarray:
    """Closest point on the box surface (inside: projection onto the nearest side)."""
    out = np.clip(p, lo, hi)
    inside = np.all((p > lo) & (p < hi), axis=1)
    gaps = np.concatenate([p - lo, hi - p], axis=1)[inside]  # (n, 6)
    side = np.argmin(gaps, axis=1)
    rows = np.flatnonzero(inside)
    out[rows, side % 3] = np.where(side < 3, lo[side % 3], hi[side % 3])
    return out


def icosphere(subdivisions: int, radius: float) -> TriangleMesh:
    t = (1.0 + 5.0**0.5) / 2.0
    v = np.array([(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
                  (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)],
                 dtype=float)
    f = np.array([(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9),
                  (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2),
                  (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10),
                  (8, 6, 7), (9, 8, 1)])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(subdivisions):
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        mid = v[unique].mean(axis=1)
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        ab, bc, ca = len(v) + inverse.reshape(3, -1)
        v = np.concatenate([v, mid])
        a, b, c = f.T
        f = np.concatenate([np.stack(x, axis=1) for x in
                            ((a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca))])
    return TriangleMesh(radius * v, f)


def torus(major: float, minor: float, n_u: int, n_v: int) -> TriangleMesh:
    u = 2 * np.pi * np.arange(n_u)[:, None] / n_u
    w = 2 * np.pi * np.arange(n_v)[None, :] / n_v
    ring = major + minor * np.cos(w)
    v = np.stack(np.broadcast_arrays(ring * np.cos(u), ring * np.sin(u), minor * np.sin(w)),
                 axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n_u), np.arange(n_v), indexing="ij")
    a, b = i * n_v + j, (i + 1) % n_u * n_v + j
    c, d = (i + 1) % n_u * n_v + (j + 1) % n_v, i * n_v + (j + 1) % n_v
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                        np.stack([a, c, d], -1).reshape(-1, 3)])
    mesh = TriangleMesh(v, f)
    return mesh if volume(mesh) > 0 else TriangleMesh(v, f[:, ::-1])


L_SIZE, L_HEIGHT = 0.05, 0.04  # arm width s, extrusion height h


def l_prism() -> TriangleMesh:
    """[0, 2s] x [0, s] union [0, s] x [0, 2s], extruded over z in [0, h]: 20 triangles.

    The concave (re-entrant) edge is the vertical line x = y = s.
    """
    poly = L_SIZE * np.array([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)], dtype=float)
    v = np.concatenate([np.c_[poly, np.zeros(6)], np.c_[poly, np.full(6, L_HEIGHT)]])
    top = [(6, 7, 8), (6, 8, 9), (6, 9, 10), (6, 10, 11)]  # fan from (0, 0): inside the L
    bottom = [(0, c, b) for _, b, c in ((0, 1, 2), (0, 2, 3), (0, 3, 4), (0, 4, 5))]
    sides = []
    for i in range(6):
        j = (i + 1) % 6
        sides += [(i, j, j + 6), (i, j + 6, i + 6)]
    return TriangleMesh(v, np.array(top + bottom + sides))


def winding_number(mesh: TriangleMesh, p: np.ndarray) -> np.ndarray:
    """Generalised winding number (van Oosterom-Strackee solid angles): 1 inside, 0 out."""
    out = np.empty(len(p))
    for s in range(0, len(p), 64):
        r = mesh.triangles[None] - p[s:s + 64, None, None]
        a, b, c = r[:, :, 0], r[:, :, 1], r[:, :, 2]
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        num = np.einsum("qfi,qfi->qf", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("qfi,qfi->qf", a, b) * lc
               + np.einsum("qfi,qfi->qf", b, c) * la + np.einsum("qfi,qfi->qf", c, a) * lb)
        out[s:s + 64] = np.arctan2(num, den).sum(axis=1) / (2 * np.pi)
    return out


def trimesh_signed_distance(mesh: TriangleMesh, p: np.ndarray) -> np.ndarray:
    """Reference: trimesh's exact point-triangle closest points over all faces, signed by
    the winding number, negative inside (trimesh.proximity.signed_distance needs rtree)."""
    n_f = mesh.n_faces
    closest = trimesh.triangles.closest_point(np.tile(mesh.triangles, (len(p), 1, 1)),
                                              np.repeat(p, n_f, axis=0))
    dist = np.linalg.norm(closest - np.repeat(p, n_f, axis=0), axis=1).reshape(-1, n_f)
    return np.where(winding_number(mesh, p) > 0.5, -1.0, 1.0) * dist.min(axis=1)


# --------------------------------------------------------------------------------------
# box: every Voronoi region against the analytic SDF
# --------------------------------------------------------------------------------------


def test_box_signed_distance_closest_point_and_direction_match_analytic_sdf():
    rng = np.random.default_rng(0)
    mid, half = 0.5 * (BOX_LO + BOX_HI), 0.5 * (BOX_HI - BOX_LO)
    # random points inside and around, plus points built in each region kind
    points = [mid + rng.uniform(-3, 3, (4000, 3)) * half,
              mid + rng.uniform(-1, 1, (1000, 3)) * half]
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T  # 8 octants
    off = np.array([0.011, 0.023, 0.017])
    points.append(mid + signs * (half + off))  # vertex regions
    for axis in range(3):
        face = np.tile(mid, (2, 1))
        face[:, axis] += np.array([-1, 1]) * (half[axis] + off[axis])
        points.append(face)  # face regions
        edge = mid + signs * (half + off)
        edge[:, axis] = mid[axis] + 0.3 * half[axis]
        points.append(edge)  # edge regions
    p = np.concatenate(points)

    md = MeshDistance(box_mesh())
    sd, closest, direction = md.query(p)
    np.testing.assert_allclose(sd, box_sdf(p), rtol=0, atol=1e-12)
    np.testing.assert_allclose(closest, box_closest(p), rtol=0, atol=1e-12)
    np.testing.assert_allclose(box_sdf(closest), 0.0, atol=1e-12)  # on the box surface
    expected = (closest - p) / np.linalg.norm(closest - p, axis=1, keepdims=True)
    np.testing.assert_allclose(direction, expected, atol=1e-12)
    np.testing.assert_array_equal(md.contains(p), box_sdf(p) < 0)


def test_box_surface_points_have_zero_distance_and_inward_pseudonormal_direction():
    md = MeshDistance(box_mesh())
    mid, half = 0.5 * (BOX_LO + BOX_HI), 0.5 * (BOX_HI - BOX_LO)
    # Side centres (on a quad diagonal: an edge between coplanar faces), edge midpoints and
    # corners. The direction there is minus the pseudonormal of the closest feature; at a
    # box edge or corner, rounding decides whether that feature is the edge/vertex or an
    # adjacent face, so any normalised sum of the adjacent side normals is correct.
    corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T.astype(float)
    edges = np.array([c * (np.arange(3) != axis) for c in corners for axis in range(3)])
    for n in (BOX_SIDE_NORMALS, edges, corners):
        p = mid + n * half
        sd, closest, direction = md.query(p)
        np.testing.assert_allclose(sd, 0.0, atol=1e-12)
        np.testing.assert_allclose(closest, p, atol=1e-12)
        for point_n, d in zip(n, direction):
            sides = [np.eye(3)[i] * point_n[i] for i in range(3) if point_n[i]]
            allowed = [sum(c) / np.sqrt(r) for r in range(1, len(sides) + 1)
                       for c in itertools.combinations(sides, r)]
            assert min(np.abs(-d - a).max() for a in allowed) < 1e-12
        if n is BOX_SIDE_NORMALS:
            np.testing.assert_allclose(direction, -n, atol=1e-12)


def test_query_keeps_leading_shape_and_handles_empty_input_and_faces():
    md = MeshDistance(box_mesh())
    p = np.array([0.2, -0.1, 0.2])  # above the +z side
    sd, closest, direction, face = md.query(p, return_face=True)
    assert sd.shape == () and closest.shape == (3,) and direction.shape == (3,)
    assert np.isclose(sd, 0.12) and face // 2 == 1  # a +z triangle
    grid = np.zeros((2, 5, 3)) + p
    assert md.query(grid)[0].shape == (2, 5) and md.query(grid)[1].shape == (2, 5, 3)
    empty = md.query(np.zeros((0, 3)), return_face=True)
    assert [x.shape for x in empty] == [(0,), (0, 3), (0, 3), (0,)]
    np.testing.assert_array_equal(md.closest_face(np.array([[0.2, -0.1, -1.0]])) // 2, [0])
    with pytest.raises(ValueError):
        md.query(np.zeros((4, 2)))


# --------------------------------------------------------------------------------------
# icosphere: tessellation bound, exact sign, pruning equals brute force
# --------------------------------------------------------------------------------------

SPHERE_R = 0.05


@pytest.fixture(scope="module")
def sphere() -> TriangleMesh:
    mesh = icosphere(4, SPHERE_R)
    assert mesh.n_faces == 5120
    return mesh


def test_icosphere_distance_within_tessellation_bound_and_sign_exact(sphere):
    rng = np.random.default_rng(1)
    p = rng.uniform(-0.1, 0.1, (10_000, 3))  # the 0.2 m cube about the centre
    sd = MeshDistance(sphere).query(p)[0]
    # The polyhedron lies between the sphere and the sphere shrunk by the largest
    # face-plane gap, so |sd - (|p| - R)| is at most that gap.
    normals = face_normals(sphere)
    plane = np.einsum("fi,fi->f", normals, sphere.triangles[:, 0])
    gap = SPHERE_R - plane.min()
    assert 0 < gap < 2e-4
    assert np.all(np.abs(sd - (np.linalg.norm(p, axis=1) - SPHERE_R)) <= gap + 1e-12)
    # convex polyhedron: inside iff below every face plane, and the inside distance is
    # exactly the nearest plane's
    height = np.concatenate([(chunk @ normals.T - plane).max(axis=1)
                             for chunk in np.array_split(p, 20)])
    assert np.all((sd < 0) == (height < 0))
    inside = height < 0
    assert 500 < inside.sum() < 9500
    np.testing.assert_allclose(sd[inside], height[inside], rtol=0, atol=1e-12)


@pytest.mark.parametrize("k", [1, 32])
def test_icosphere_pruned_query_equals_brute_force_all_faces(sphere, k):
    rng = np.random.default_rng(2)
    surface, normal, _ = sample_surface(sphere, 800, rng)
    p = np.concatenate([
        rng.uniform(-0.1, 0.1, (1500, 3)),  # mostly far: the descent
        surface + normal * rng.uniform(-2e-3, 2e-3, (800, 1)),  # near: certificate (k=32)
        rng.normal(size=(200, 3)) * 2.0,  # metres away
    ])
    md = MeshDistance(sphere, k=k)
    sd, closest, direction, face = md.query(p, return_face=True)
    sd_ref, closest_ref, direction_ref, _ = md.query_exhaustive(p, return_face=True)
    assert np.abs(sd - sd_ref).max() < 1e-12
    assert np.abs(closest - closest_ref).max() < 1e-12
    assert np.abs(direction - direction_ref).max() < 1e-9
    # the face index holds the closest point (ties at shared edges may name either face)
    assert np.all(np.abs(np.einsum("ij,ij->i", closest - sphere.vertices[sphere.faces[face, 0]],
                                   face_normals(sphere)[face])) < 1e-12)
    assert md.stats.n_queries == len(p) and md.stats.n_descended > 0
    if k == 32:
        assert md.stats.n_certified > 0  # both paths were exercised


def test_near_surfaces_projects_each_point_onto_its_own_mesh_as_the_single_mesh_query(sphere):
    # Two meshes that overlap in space: the answer must come from the mesh asked for,
    # never the other one, and equal the exact closest point near the surface.
    meshes = [sphere, box_mesh(np.array([-0.02, -0.03, -0.01]), np.array([0.08, 0.03, 0.04]))]
    exact = [MeshDistance(m) for m in meshes]
    near = NearSurfaces(exact)
    rng = np.random.default_rng(5)
    ids = rng.integers(0, 2, 400)
    points = np.empty((400, 3))
    for i, mesh in enumerate(meshes):
        sel = ids == i
        surf, normal, _ = sample_surface(mesh, int(sel.sum()), rng)
        points[sel] = surf + normal * rng.uniform(-5e-4, 5e-4, (int(sel.sum()), 1))
    closest, normals = near.closest_near(ids, points, k=16)
    for i, md in enumerate(exact):
        sel = ids == i
        _, closest_ref, _ = md.query(points[sel])
        assert np.abs(closest[sel] - closest_ref).max() < 1e-12
        face = md.closest_face(points[sel])
        # the normal is that of a face holding the closest point (ties: either face)
        gap = np.einsum("ij,ij->i", closest[sel] - meshes[i].vertices[meshes[i].faces[face, 0]],
                        normals[sel])
        assert np.abs(gap).max() < 1e-9
        assert np.allclose(np.linalg.norm(normals[sel], axis=1), 1.0)


def test_results_do_not_depend_on_chunking(sphere):
    rng = np.random.default_rng(3)
    p = rng.uniform(-0.08, 0.08, (3000, 3))
    ref = MeshDistance(sphere).query(p)
    small = MeshDistance(sphere, chunk_size=7)
    small._max_pairs = 256  # force the descent to split its batches too
    for a, b in zip(ref, small.query(p)):
        np.testing.assert_array_equal(a, b)


# --------------------------------------------------------------------------------------
# non-convex meshes: concave edge of an L prism, torus against trimesh
# --------------------------------------------------------------------------------------


def test_l_prism_sign_and_distance_around_the_concave_edge():
    mesh = l_prism()
    assert is_watertight(mesh) and np.isclose(volume(mesh), 3 * L_SIZE**2 * L_HEIGHT)
    md = MeshDistance(mesh)
    rng = np.random.default_rng(4)
    s, h = L_SIZE, L_HEIGHT
    # outside, in the notch x > s, y > s (and around it): distance to the union of the
    # two boxes is the smaller of their distances
    p = np.c_[rng.uniform(0.8 * s, 2.5 * s, (3000, 2)), rng.uniform(-0.3 * h, 1.3 * h, 3000)]
    box1 = box_sdf(p, np.zeros(3), np.array([2 * s, s, h]))
    box2 = box_sdf(p, np.zeros(3), np.array([s, 2 * s, h]))
    out = (box1 > 0) & (box2 > 0)
    assert out.sum() > 1000
    sd = md.query(p[out])[0]
    np.testing.assert_allclose(sd, np.minimum(box1, box2)[out], rtol=0, atol=1e-12)
    # inside, in the corner square next to the concave edge x = y = s: the nearest
    # boundary is that edge (or a wall or cap if nearer)
    q = np.c_[rng.uniform(0.7 * s, s, (2000, 2)), rng.uniform(0.1 * h, 0.9 * h, 2000)]
    x, y, z = q.T
    expected = -np.min([np.hypot(s - x, s - y), x, y, z, h - z], axis=0)
    sd, closest, _ = md.query(q)
    np.testing.assert_allclose(sd, expected, rtol=0, atol=1e-12)
    assert np.all(sd < 0)
    edge = np.hypot(s - x, s - y) < np.min([z, h - z], axis=0)
    np.testing.assert_allclose(closest[edge, :2], s, atol=1e-12)  # on the concave edge


def test_l_prism_and_torus_match_trimesh_closest_points_with_winding_sign():
    rng = np.random.default_rng(5)
    ring = torus(0.1, 0.03, 40, 20)
    assert is_watertight(ring) and ring.n_faces == 1600
    angle = rng.uniform(0, 2 * np.pi, 150)
    radial = rng.uniform(0.05, 0.15, 150)  # includes the hole and the saddle region
    p_ring = np.concatenate([
        rng.uniform([-0.15, -0.15, -0.05], [0.15, 0.15, 0.05], (150, 3)),
        np.c_[radial * np.cos(angle), radial * np.sin(angle), rng.uniform(-0.04, 0.04, 150)],
    ])
    p_l = rng.uniform(-0.02, 0.12, (300, 3))
    for mesh, p in ((ring, p_ring), (l_prism(), p_l)):
        sd = MeshDistance(mesh).query(p)[0]
        ref = trimesh_signed_distance(mesh, p)
        assert (ref < 0).sum() >= 20 and (ref > 0).sum() >= 20
        np.testing.assert_allclose(sd, ref, rtol=0, atol=1e-9)


def test_torus_matches_trimesh_proximity_signed_distance():
    pytest.importorskip("rtree")  # trimesh's proximity queries need it
    ring = torus(0.1, 0.03, 40, 20)
    p = np.random.default_rng(6).uniform(-0.15, 0.15, (300, 3))
    reference = trimesh.Trimesh(ring.vertices, ring.faces, process=False)
    # trimesh's sign convention is the opposite one: positive inside
    expected = -trimesh.proximity.signed_distance(reference, p)
    np.testing.assert_allclose(MeshDistance(ring).query(p)[0], expected, atol=1e-9)


# --------------------------------------------------------------------------------------
# surface sampling
# --------------------------------------------------------------------------------------


def test_sample_surface_points_lie_on_faces_with_outward_unit_normals():
    mesh = box_mesh()
    points, normals, face = sample_surface(mesh, 5000, np.random.default_rng(7))
    assert points.shape == (5000, 3) and normals.shape == (5000, 3) and face.shape == (5000,)
    sd = MeshDistance(mesh).query(points)[0]
    assert np.abs(sd).max() < 1e-12
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-15)
    np.testing.assert_array_equal(normals, BOX_SIDE_NORMALS[face // 2])
    assert np.all(np.abs(box_sdf(points)) < 1e-15)


def test_sample_surface_is_area_uniform_across_and_within_faces():
    mesh = box_mesh()
    n = 60_000
    points, _, face = sample_surface(mesh, n, np.random.default_rng(8))
    # across the six sides (areas 0.02, 0.012 and 0.006 m^2, in pairs): counts within
    # 3 sigma of the binomial expectation, and a chi-square far below its 0.1 % tail
    area = face_areas(mesh).reshape(6, 2).sum(axis=1)
    expected = n * area / area.sum()
    counts = np.bincount(face // 2, minlength=6)
    assert np.all(np.abs(counts - expected) < 3 * np.sqrt(expected * (1 - area / area.sum())))
    assert ((counts - expected) ** 2 / expected).sum() < 20.5  # chi2(5) 99.9 % quantile
    # within the +z side (two triangles): its quadrants get equal shares; without the
    # square root in the barycentric draw, samples crowd toward a corner of each triangle
    top = points[face // 2 == 1]
    mid = 0.5 * (BOX_LO + BOX_HI)
    quadrant = 2 * (top[:, 0] > mid[0]) + (top[:, 1] > mid[1])
    share = np.bincount(quadrant, minlength=4)
    assert np.all(np.abs(share - len(top) / 4) < 3 * np.sqrt(len(top) * 3 / 16))


def test_sample_surface_face_mask_excludes_faces_and_is_reproducible():
    mesh = box_mesh()
    mask = np.ones(12, dtype=bool)
    mask[[2, 3, 7]] = False  # the +z side and one -y triangle
    a = sample_surface(mesh, 3000, np.random.default_rng(9), face_mask=mask)
    b = sample_surface(mesh, 3000, np.random.default_rng(9), face_mask=mask)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.isin(a[2], [2, 3, 7]).any()
    assert np.all(a[0][:, 2] < BOX_HI[2] - 1e-9) or np.all(a[2] // 2 != 1)
    assert set(np.unique(a[2])) == set(np.flatnonzero(mask))
    with pytest.raises(ValueError):
        sample_surface(mesh, 10, np.random.default_rng(0), face_mask=np.zeros(12, bool))


# --------------------------------------------------------------------------------------
# OBJ input/output, watertightness, areas and volumes
# --------------------------------------------------------------------------------------


def test_obj_round_trip_is_exact_to_the_decimals_and_byte_deterministic(tmp_path, sphere):
    rng = np.random.default_rng(10)
    mesh = TriangleMesh(sphere.vertices + rng.normal(size=sphere.vertices.shape) * 1e-3
                        + [0.5, -1.25, 3.0], sphere.faces)
    for decimals in (6, 3):
        first, second, again = (tmp_path / f"{name}{decimals}.obj"
                                for name in ("first", "second", "again"))
        save_obj(mesh, first, decimals=decimals)
        save_obj(mesh, again, decimals=decimals)
        loaded = load_obj(first)
        np.testing.assert_array_equal(loaded.faces, mesh.faces)
        assert np.abs(loaded.vertices - mesh.vertices).max() <= 0.5 * 10.0**-decimals + 1e-12
        save_obj(loaded, second, decimals=decimals)  # written values reproduce themselves
        assert first.read_bytes() == second.read_bytes() == again.read_bytes()
    lines = (tmp_path / "first6.obj").read_text().splitlines()
    assert lines[0].startswith("v ") and len(lines[0].split()[1].split(".")[1]) == 6
    face_lines = [ln for ln in lines if ln.startswith("f ")]
    assert len(face_lines) == mesh.n_faces
    assert min(int(i) for ln in face_lines for i in ln.split()[1:]) == 1  # 1-based


def test_load_obj_tolerates_normals_comments_slashes_negative_indices_and_quads(tmp_path):
    path = tmp_path / "mixed.obj"
    path.write_text(
        "# a unit square and a triangle\n"
        "o thing\nv 0 0 0\nv 1 0 0 1.0\nv 1 1 0\nv 0 1 0\n"
        "vn 0 0 1\nvt 0 0\ns off\n"
        "f 1//1 2//1 3//1 4//1\n"  # quad -> fan (1 2 3), (1 3 4)
        "f -4/1/1 -3/1/1 -1/1/1  # trailing comment\n")
    mesh = load_obj(path)
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [0, 2, 3], [0, 1, 3]])
    np.testing.assert_array_equal(mesh.vertices[1], [1.0, 0.0, 0.0])
    assert TriangleMesh.load_obj(path).n_faces == 3


def test_is_watertight_true_when_closed_and_false_when_a_face_is_removed_or_flipped(sphere):
    for mesh in (box_mesh(), sphere, l_prism(), torus(0.1, 0.03, 12, 8)):
        assert is_watertight(mesh)
        removed = TriangleMesh(mesh.vertices, mesh.faces[1:])
        flipped_faces = mesh.faces.copy()
        flipped_faces[0] = flipped_faces[0, ::-1]
        flipped = TriangleMesh(mesh.vertices, flipped_faces)
        doubled = TriangleMesh(mesh.vertices, np.concatenate([mesh.faces, mesh.faces[:1]]))
        assert not is_watertight(removed)
        assert not is_watertight(flipped)
        assert not is_watertight(doubled)
    with pytest.raises(ValueError):
        MeshDistance(TriangleMesh(box_mesh().vertices, box_mesh().faces[1:]))


def test_normals_areas_and_signed_volume_of_box_and_sphere(sphere):
    box = box_mesh()
    size = BOX_HI - BOX_LO
    np.testing.assert_array_equal(face_normals(box), np.repeat(BOX_SIDE_NORMALS, 2, axis=0))
    assert np.isclose(surface_area(box), 2 * (size[0] * size[1] + size[1] * size[2]
                                              + size[0] * size[2]), rtol=1e-14)
    assert np.isclose(volume(box), np.prod(size), rtol=1e-12)
    inverted = TriangleMesh(box.vertices, box.faces[:, ::-1])
    assert np.isclose(volume(inverted), -np.prod(size), rtol=1e-12)
    # inscribed polyhedron: a little less than the ball, and outward normals
    assert 0.99 * 4 / 3 * np.pi * SPHERE_R**3 < volume(sphere) < 4 / 3 * np.pi * SPHERE_R**3
    centroids = sphere.triangles.mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", face_normals(sphere), centroids) > 0)
