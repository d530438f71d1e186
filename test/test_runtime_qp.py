"""qp_checker_node's logic: the history by stamp, waiting clouds, drops, /contact_score."""

from __future__ import annotations

import numpy as np
import pytest

from cdm_ros.robot.contact_wrench import contact_wrench
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import robot_surface, to_base
from cdm_ros.runtime.qp_runtime import TAU, WRENCH, Q, QPRuntime, report

MS = 1_000_000


@pytest.fixture(scope="module")
def contact():
    """A true contact at q: point (3,) m on link (where the surface is smooth within
    2 mm), force (3,) N inside the cone, W (13,)."""
    rng = np.random.default_rng(4)
    q = np.array([0.1, 0.5, -0.2, 1.2, 0.3, 0.4, 0.0])
    kin = Kinematics()
    kin.update(q)
    pos, rot = kin.link_poses()
    surface = robot_surface()
    while True:  # away from the shells' sharp edges: 1 mm of scatter must not turn the cone
        links, points, normals = surface.sample(1, rng)
        link = int(links[0])
        if surface.is_smooth(link, points[:1])[0]:
            break
    point = to_base(np.array([link]), points[:1], pos, rot)[0]
    force = -15.0 * (rot[link] @ normals[0])  # pushing along the inward normal
    w = contact_wrench(kin, np.array([link]), point[None], force[None])
    return q, point, force, w


def add_sample(rt: QPRuntime, k: int, q, w) -> None:
    rt.add_input(TAU, k * MS, w[:7])
    rt.add_input(WRENCH, k * MS, w[7:])
    rt.add_input(Q, k * MS, q)


def test_cloud_is_scored_at_its_stamp(contact) -> None:
    q, point, force, w = contact
    rt = QPRuntime(buffer_s=0.05)
    rng = np.random.default_rng(0)
    cloud = point + rng.normal(0.0, 0.001, (64, 3))
    for k in range(1, 11):
        add_sample(rt, k, q, w if k == 10 else np.zeros(13))
    rt.add_samples(10 * MS, cloud)
    rt.add_markers(10 * MS, 1)
    (req,) = rt.ready_requests()
    scored = rt.score(req)
    statuses = dict(report(scored))
    assert set(statuses) == {"clusters", "best_of_samples", "samples"}
    clusters = statuses["clusters"]
    for key in ("qp_error", "jts_error_nm", "base_f_error_n", "base_t_error_nm", "link_1",
                "point_1_x_m", "center_1_z_m", "force_1_y_n"):
        assert key in clusters
    assert clusters["qp_error"] < 0.5  # 1 mm of scatter around the true point
    np.testing.assert_allclose([clusters[f"force_1_{a}_n"] for a in "xyz"], force, atol=1.0)
    assert statuses["best_of_samples"]["qp_error"] <= statuses["samples"]["median_single_qp_error"]
    assert statuses["samples"]["n_samples"] == 64 and rt.stats.scored == 1


def test_waiting_and_dropped_clouds(contact) -> None:
    q, point, _, w = contact
    rt = QPRuntime(buffer_s=0.005, max_pending=2)
    add_sample(rt, 1, q, w)
    rt.add_samples(3 * MS, np.tile(point, (8, 1)))  # before its DOB sample arrived
    rt.add_markers(3 * MS, 1)
    assert rt.ready_requests() == [] and len(rt.pending) == 1
    add_sample(rt, 2, q, w)
    add_sample(rt, 4, q, w)  # the history passed stamp 3 without it
    assert rt.ready_requests() == [] and rt.stats.dropped["no_dob_sample"] == 1
    for k in range(5, 9):
        add_sample(rt, k, q, w)
        rt.add_samples(k * MS, np.tile(point, (8, 1)))
        rt.add_markers(k * MS, 1)
    assert rt.stats.dropped["backlog"] == 2 and len(rt.ready_requests()) == 2
    assert 1 * MS not in rt.history  # older than buffer_s
    rt.add_markers(9 * MS, 0)  # a no-contact marker array has no cloud
    assert not rt.clouds.pending_exact[1]
