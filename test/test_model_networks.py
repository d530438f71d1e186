"""The networks and their inputs (cdm_ros/model): shapes, frames, layouts, targets."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_model_fixtures import TINY_DENOISER, one_torch_thread, synthetic_windows, tiny_sdf

from cdm_ros.model.data import WindowData
from cdm_ros.model.denoiser import Denoiser, DenoiserConfig
from cdm_ros.model.features import SDF_FEATURE_DIM, quat_to_rotation, sdf_feature_vector
from cdm_ros.model.sdf_data import sample_sdf_points
from cdm_ros.observation import GLOBAL_FEATURE_DIM, N_LINKS
from cdm_ros.robot.build_description import quat_to_matrix
from cdm_ros.robot.surface import robot_surface

pytestmark = pytest.mark.usefixtures(one_torch_thread.__name__)


def test_quat_to_rotation_matches_the_robot_description() -> None:
    rng = np.random.default_rng(0)
    quats = rng.standard_normal((5, 7, 4)).astype(np.float32)
    rot = quat_to_rotation(quats)
    assert rot.shape == (5, 7, 3, 3) and rot.dtype == np.float32
    np.testing.assert_allclose(rot[2, 3], quat_to_matrix(tuple(quats[2, 3])), atol=1e-6)
    eye = np.broadcast_to(np.eye(3), rot.shape)
    np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2), eye, atol=1e-5)


def test_sdf_feature_layout_is_link_major() -> None:
    d = np.arange(2 * N_LINKS, dtype=np.float32).reshape(2, N_LINKS)
    g = np.ones((2, N_LINKS, 3), np.float32) * -1
    feat = sdf_feature_vector(d, g)
    assert feat.shape == (2, SDF_FEATURE_DIM)
    np.testing.assert_array_equal(feat[:, 0::4], d)
    np.testing.assert_array_equal(feat[:, 1:4], -1)
    torch_feat = sdf_feature_vector(torch.from_numpy(d), torch.from_numpy(g))
    np.testing.assert_array_equal(torch_feat.numpy(), feat)


def test_sdf_frames_base_to_link_and_back() -> None:
    """A point given in base_link equals the same point given in link frames: moving the
    robot (link poses) and the point together leaves distances unchanged and rotates g."""
    sdf = tiny_sdf()
    rng = np.random.default_rng(1)
    points = torch.from_numpy(rng.normal(0, 0.3, (20, 3)).astype(np.float32))
    rot = torch.from_numpy(quat_to_rotation(rng.standard_normal((N_LINKS, 4)).astype(np.float32)))
    pos = torch.from_numpy(rng.normal(0, 0.2, (N_LINKS, 3)).astype(np.float32))
    turn = torch.from_numpy(quat_to_rotation(np.array([0.9, 0.1, -0.3, 0.2], np.float32)))
    shift = torch.tensor([0.1, -0.2, 0.3])
    with torch.no_grad():
        d, g = sdf(points, pos, rot)
        d2, g2 = sdf(points @ turn.T + shift, pos @ turn.T + shift, turn @ rot)
    np.testing.assert_allclose(d2.numpy(), d.numpy(), atol=1e-5)
    np.testing.assert_allclose(g2.numpy(), (g @ turn.T).numpy(), atol=1e-4)
    # batched poses give the same as one pose at a time
    with torch.no_grad():
        db, gb = sdf(points.expand(3, -1, -1), pos.expand(3, -1, -1), rot.expand(3, -1, -1, -1))
    np.testing.assert_allclose(db[1].numpy(), d.numpy(), atol=1e-6)
    assert gb.shape == (3, 20, N_LINKS, 3)


def test_sdf_training_targets_are_exact() -> None:
    surface = robot_surface()
    pts = sample_sdf_points(surface, 50, 20, np.random.default_rng(2))
    assert pts["x"].shape == (N_LINKS, 70, 3)
    d, _, g = surface.signed_distance_link(4, pts["x"][4].astype(float))
    np.testing.assert_allclose(pts["d"][4], d, atol=1e-6)
    np.testing.assert_allclose(pts["g"][4], g, atol=1e-6)
    # n is the outward normal: -g outside, g inside
    sign = np.where(pts["d"] < 0, -1.0, 1.0)[..., None]
    np.testing.assert_allclose(pts["n"], -sign * pts["g"], atol=1e-6)
    assert (np.abs(pts["d"][:, :50]) < 0.3).all()  # near points really are near


@pytest.mark.parametrize("use_sdf", [True, False])
def test_denoiser_encode_step_split(use_sdf: bool) -> None:
    torch.manual_seed(0)
    net = Denoiser(DenoiserConfig(**TINY_DENOISER, use_sdf=use_sdf)).eval()
    gf, hist = torch.randn(3, GLOBAL_FEATURE_DIM), torch.randn(3, 64, 3)
    x, feat = torch.randn(3, 10, 3), torch.randn(3, 10, SDF_FEATURE_DIM)
    k = torch.tensor([1, 50, 1000])
    feat = feat if use_sdf else None
    with torch.no_grad():
        cond = net.encode(gf, hist)
        eps = net.step(x, feat, cond, k)
        assert cond.shape == (3, TINY_DENOISER["cond_dim"]) and eps.shape == (3, 10, 3)
        torch.testing.assert_close(net(gf, hist, x, feat, k), eps)
        # points are independent samples: permuting them permutes the outputs
        perm = torch.randperm(10)
        eps_perm = net.step(x[:, perm], None if feat is None else feat[:, perm], cond, k)
        torch.testing.assert_close(eps_perm, eps[:, perm])
        # the history is a set: its order does not matter, its size may change
        torch.testing.assert_close(net.encode(gf, hist[:, torch.randperm(64)]), cond)
        assert net.encode(gf, hist[:, :16]).shape == cond.shape
    assert (net.point_film is None) == (not use_sdf)


def test_denoiser_with_sdf_needs_features() -> None:
    net = Denoiser(DenoiserConfig(**TINY_DENOISER))
    with pytest.raises(ValueError, match="sdf_feat"):
        net.step(torch.randn(1, 4, 3), None, torch.randn(1, 16), torch.tensor([3]))


def test_targets_duplicate_the_contacts() -> None:
    data = synthetic_windows(40, 3)
    norm = data.normalization()
    idx = np.arange(40)
    x0 = data.target_points(idx, 6, norm)
    r = norm.normalize_points(data.arrays["contact_points"])
    dual = data.arrays["n_contacts"] == 2
    assert x0.shape == (40, 6, 3) and np.isfinite(x0).all()
    np.testing.assert_allclose(x0[~dual], np.repeat(r[~dual, :1], 6, axis=1), atol=1e-6)
    np.testing.assert_allclose(x0[dual][:, 0::2], np.repeat(r[dual, :1], 3, axis=1), atol=1e-6)
    np.testing.assert_allclose(x0[dual][:, 1::2], np.repeat(r[dual, 1:], 3, axis=1), atol=1e-6)
    np.testing.assert_array_equal(data.dual_labels(idx), (data.arrays["state"] != 0))


def test_held_out_split_is_by_trajectory() -> None:
    data = synthetic_windows(200, 4)
    train, val = data.split_by_trajectory(0.2, seed=0)
    assert len(train) + len(val) == len(data)
    assert not set(train.arrays["trajectory"]) & set(val.arrays["trajectory"])
    again = data.split_by_trajectory(0.2, seed=0)[1]
    np.testing.assert_array_equal(again.arrays["trajectory"], val.arrays["trajectory"])


def test_window_data_global_features_layout() -> None:
    data = synthetic_windows(8, 5)
    feat = data.global_features(np.arange(8), data.normalization())
    assert feat.shape == (8, GLOBAL_FEATURE_DIM) and feat.dtype == np.float32
    pos, rot = data.link_poses(np.array([1, 2]))
    assert pos.shape == (2, N_LINKS, 3) and rot.shape == (2, N_LINKS, 3, 3)


def test_window_data_loads_a_dataset_folder(tmp_path) -> None:
    from cdm_ros.dataset.shards import SAMPLE_FIELDS, write_shard

    src = synthetic_windows(12, 6).arrays
    arrays = {k: src.get(k, np.zeros((12, 1), np.float32)) for k in SAMPLE_FIELDS}
    write_shard(tmp_path / "shard_00000.npz", arrays, {"seed": 6})
    loaded = WindowData.load(tmp_path)
    assert len(loaded) == 12
    np.testing.assert_array_equal(loaded.arrays["state"], src["state"])
