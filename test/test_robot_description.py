"""The committed robot description is exactly what the generator makes, and is sound."""

from __future__ import annotations

import numpy as np
import pytest

from cdm_ros.robot import gen3_parameters as gp
from cdm_ros.robot.generate import DESCRIPTION_DIR, MESH_SUBDIR, URDF_NAME, generate
from cdm_ros.robot.mesh_geometry import is_watertight, load_obj, volume
from cdm_ros.robot.surface import interface_planes, robot_surface

BODIES = [gp.BASE.name, *(p.name for p in gp.ARM)]


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory):
    pytest.importorskip("skimage")  # generation-time dependency (the dev extra)
    out = tmp_path_factory.mktemp("description")
    generate(out)
    return out


def test_regenerated_urdf_is_identical(regenerated):
    assert (regenerated / URDF_NAME).read_text() == (DESCRIPTION_DIR / URDF_NAME).read_text()


@pytest.mark.parametrize("body", BODIES)
def test_regenerated_mesh_is_identical(regenerated, body):
    fresh = load_obj(regenerated / MESH_SUBDIR / f"{body}.obj")
    shipped = load_obj(DESCRIPTION_DIR / MESH_SUBDIR / f"{body}.obj")
    assert np.array_equal(fresh.faces, shipped.faces)
    assert np.abs(fresh.vertices - shipped.vertices).max() <= 1e-6  # the OBJ's decimals


@pytest.mark.parametrize("body", BODIES)
def test_every_link_mesh_is_closed_watertight_and_outward(body):
    mesh = load_obj(DESCRIPTION_DIR / MESH_SUBDIR / f"{body}.obj")
    assert is_watertight(mesh)
    assert volume(mesh) > 0


def test_link_meshes_are_actuator_sized_and_non_convex():
    from scipy.spatial import ConvexHull

    for index, mesh in enumerate(robot_surface().meshes):
        hull = ConvexHull(mesh.vertices)
        # Two housings joined by a tube are clearly concave; the bracelet (one housing
        # and the tool flange) only at the flange's step.
        limit = 0.9 if index + 1 < len(gp.ARM) else 0.995
        assert volume(mesh) < limit * hull.volume
        width = gp.ACTUATOR_RADIUS[gp.ARM[index].large_actuator] * 2
        extent_x = np.ptp(mesh.vertices[:, 0])  # across the link's own housing (axis z)
        assert extent_x == pytest.approx(width, abs=0.002)


def test_only_faces_on_joint_interface_planes_are_untouchable():
    surface = robot_surface()
    for index, (mesh, touchable) in enumerate(zip(surface.meshes, surface.touchable)):
        assert 0 < (~touchable).sum() < 0.2 * len(touchable)  # some caps, mostly surface
        tri = mesh.vertices[mesh.faces[~touchable]]  # (k, 3, 3)
        on_a_plane = np.zeros(len(tri), dtype=bool)
        for point, normal, _ in interface_planes(index):
            on_a_plane |= np.all(np.abs((tri - point) @ normal) < 1e-6, axis=1)
        assert on_a_plane.all()
