"""The committed robot description is what the generator makes from Kinova's meshes, and
is sound: watertight shells within 1 mm of Kinova's surface, convex pieces that cover
them, touchable faces that no neighbour covers."""

from __future__ import annotations

import re

import numpy as np
import pytest

from cdm_ros.robot import gen3_parameters as gp
from cdm_ros.robot.build_description import generate
from cdm_ros.robot.loaders import (
    CONVEX_SUBDIR,
    DESCRIPTION_DIR,
    KINOVA_STL,
    KINOVA_SUBDIR,
    MESH_SUBDIR,
    TOUCHABLE_NAME,
    URDF_NAME,
)
from cdm_ros.robot.mesh_distance import MeshDistance
from cdm_ros.robot.mesh_geometry import is_watertight, load_obj, volume
from cdm_ros.robot.surface import robot_surface

BODIES = [gp.BASE.name, *(p.name for p in gp.ARM)]
REGENERATED = "bracelet_link"
"""The body the regeneration test derives again: one link (about a minute) keeps the test
short, and the derivation is the same code for every link."""
MAX_MEAN_ERROR_M, MAX_P95_ERROR_M = 1e-3, 3e-3


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory):
    for module in ("skimage", "pymeshlab", "coacd"):  # generation-time dependencies
        pytest.importorskip(module)
    out = tmp_path_factory.mktemp("description")
    generate(out, kinova_dir=DESCRIPTION_DIR / KINOVA_SUBDIR, links=(REGENERATED,))
    return out


NUMBER = re.compile(r"-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?")


def test_regenerated_urdf_is_identical(regenerated):
    """The same text, every number the same to 1e-12 relative or 1e-15 absolute: the
    inertia tensors (kg m^2, about 1e-2) are 3 x 3 products whose last bits depend on the
    CPU's BLAS kernel (on an AMD machine the diagonal differs in the 16th digit, and an
    off-diagonal term of 5e-10, a difference of products 1e-2 large, in the 9th)."""
    fresh = (regenerated / URDF_NAME).read_text()
    shipped = (DESCRIPTION_DIR / URDF_NAME).read_text()
    assert NUMBER.split(fresh) == NUMBER.split(shipped)
    a = np.array(NUMBER.findall(fresh), dtype=float)
    b = np.array(NUMBER.findall(shipped), dtype=float)
    assert len(a) == len(b) and np.allclose(a, b, rtol=1e-12, atol=1e-15)


def test_regenerated_shell_pieces_and_mask_are_identical(regenerated):
    fresh = load_obj(regenerated / MESH_SUBDIR / f"{REGENERATED}.obj")
    shipped = load_obj(DESCRIPTION_DIR / MESH_SUBDIR / f"{REGENERATED}.obj")
    assert np.array_equal(fresh.faces, shipped.faces)
    assert np.abs(fresh.vertices - shipped.vertices).max() <= 1e-6  # the OBJ's decimals
    pieces = sorted((regenerated / CONVEX_SUBDIR).glob(f"{REGENERATED}_*.obj"))
    assert [p.name for p in pieces] == [
        p.name for p in sorted((DESCRIPTION_DIR / CONVEX_SUBDIR).glob(f"{REGENERATED}_*.obj"))]
    for path in pieces:
        a, b = load_obj(path), load_obj(DESCRIPTION_DIR / CONVEX_SUBDIR / path.name)
        assert np.array_equal(a.faces, b.faces)
        assert np.abs(a.vertices - b.vertices).max() <= 1e-6
    with np.load(regenerated / TOUCHABLE_NAME) as fresh_masks, \
            np.load(DESCRIPTION_DIR / TOUCHABLE_NAME) as shipped_masks:
        for name in (p.name for p in gp.ARM):
            assert np.array_equal(fresh_masks[name], shipped_masks[name]), name


def test_the_urdf_shows_kinovas_meshes_and_collides_the_shells():
    urdf = (DESCRIPTION_DIR / URDF_NAME).read_text()
    for body in BODIES:
        assert f'<visual><geometry><mesh filename="meshes/kinova/{KINOVA_STL[body]}"/>' in urdf
        assert f'<collision><geometry><mesh filename="meshes/{body}.obj"/>' in urdf
    assert (DESCRIPTION_DIR / KINOVA_SUBDIR / "LICENSE").read_text().count("Kinova") >= 1


@pytest.mark.parametrize("body", BODIES)
def test_every_shell_is_watertight_outward_and_within_1_mm_of_kinovas_surface(body):
    from cdm_ros.robot.shells import load_stl, shell_error

    shell = load_obj(DESCRIPTION_DIR / MESH_SUBDIR / f"{body}.obj")
    assert is_watertight(shell)
    assert volume(shell) > 0
    err = shell_error(shell, load_stl(DESCRIPTION_DIR / KINOVA_SUBDIR / KINOVA_STL[body]))
    assert err.mean <= MAX_MEAN_ERROR_M, err
    assert err.p95 <= MAX_P95_ERROR_M, err


@pytest.mark.parametrize("body", BODIES)
def test_the_convex_pieces_cover_the_shell_and_stay_close_to_it(body):
    from scipy.spatial import Delaunay

    shell = load_obj(DESCRIPTION_DIR / MESH_SUBDIR / f"{body}.obj")
    pieces = [load_obj(p) for p in sorted((DESCRIPTION_DIR / CONVEX_SUBDIR).glob(f"{body}_*.obj"))]
    assert 1 <= len(pieces) <= 8
    # Points inside the shell, 1 mm and more from its surface, are inside some piece:
    # the pieces fill the solid (sockets and bores open to the air are not solid).
    distance = MeshDistance(shell)
    rng = np.random.default_rng(0)
    box = rng.uniform(shell.vertices.min(axis=0), shell.vertices.max(axis=0), (20000, 3))
    inner = box[distance.signed_distance(box) < -1e-3]
    inside = np.zeros(len(inner), dtype=bool)
    for piece in pieces:
        inside |= Delaunay(piece.vertices).find_simplex(inner) >= 0
    assert inside.mean() >= 0.99
    # ... and no piece's vertex lies far out of the shell (a false self-collision).
    for piece in pieces:
        assert distance.signed_distance(piece.vertices).max() < 5e-3


def test_link_shells_are_non_convex():
    from scipy.spatial import ConvexHull

    for mesh in robot_surface().meshes:
        assert volume(mesh) < 0.95 * ConvexHull(mesh.vertices).volume


def test_untouchable_faces_are_few_and_at_the_joints():
    from cdm_ros.robot.mesh_geometry import face_areas

    surface = robot_surface()
    for index, (mesh, touchable) in enumerate(zip(surface.meshes, surface.touchable)):
        # Covered: the joint caps and the sockets where a neighbour's housing sits
        # (open to the air when the link is alone, so part of its shell): a quarter to
        # a third of a Kinova link's shell area.
        area = face_areas(mesh)
        assert 0.1 < area[~touchable].sum() / area.sum() < 0.35, index
        joints = [np.zeros(3)]
        if index + 1 < len(gp.ARM):
            joints.append(np.array(gp.ARM[index + 1].pos))
        centres = mesh.vertices[mesh.faces[~touchable]].mean(axis=1)
        near = np.min([np.linalg.norm(centres - j, axis=1) for j in joints], axis=0)
        assert near.max() < 0.08, index  # within a housing's reach of a joint origin
