"""ONNX export (cdm_ros/model/export.py): ONNX Runtime agrees with torch for every network,
and `cdm export` writes a complete models folder and model card.

Tiny untrained networks only: nothing here depends on a trained checkpoint.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch
from test_model_fixtures import TINY_DENOISER, one_torch_thread, synthetic_windows, tiny_sdf

from cdm_ros.constants import CONTACT_STATES, DDIM_STEPS, DDIM_TAIL, N_SAMPLES
from cdm_ros.diffusion import NoiseSchedule
from cdm_ros.model import export_cli
from cdm_ros.model.classifier import ClassifierConfig, ContactClassifier
from cdm_ros.model.denoiser import Denoiser, DenoiserConfig
from cdm_ros.model.export import (
    CHECK_TOLERANCE,
    SdfExport,
    example_inputs,
    export_and_check,
    io_specs,
)
from cdm_ros.model.features import quat_to_rotation, sdf_feature_vector
from cdm_ros.model.parts import ClassifierPart, DenoiserPart, TrainData
from cdm_ros.model.train import train_part
from cdm_ros.observation import N_LINKS, Normalization

pytestmark = pytest.mark.usefixtures(one_torch_thread.__name__)

ALL_STEMS = ("sdf", "encoder", "denoiser", "encoder_nosdf", "denoiser_nosdf", "classifier")


def tiny_networks() -> dict[str, torch.nn.Module]:
    torch.manual_seed(0)
    return {"sdf": tiny_sdf(),
            "denoiser": Denoiser(DenoiserConfig(**TINY_DENOISER)).eval(),
            "denoiser_nosdf": Denoiser(DenoiserConfig(**TINY_DENOISER, use_sdf=False)).eval(),
            "classifier": ContactClassifier(ClassifierConfig(hidden=(16,))).eval()}


def run_onnx(path: Path, feed: dict[str, np.ndarray]) -> list[np.ndarray]:
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, feed)


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, dict]:
    out = tmp_path_factory.mktemp("onnx")
    networks = tiny_networks()
    return out, networks, export_and_check(networks, out)


def test_every_network_is_exported_and_checked(exported) -> None:
    out, _, files = exported
    assert set(files) == set(ALL_STEMS)
    for entry in files.values():
        assert (out / entry["file"]).is_file()
        assert entry["max_abs_diff"] <= CHECK_TOLERANCE
        session = ort.InferenceSession(str(out / entry["file"]),
                                       providers=["CPUExecutionProvider"])
        assert [i.name for i in session.get_inputs()] == [i["name"] for i in entry["inputs"]]
        assert [o.name for o in session.get_outputs()] == [o["name"] for o in entry["outputs"]]


@pytest.mark.parametrize("stem", ALL_STEMS)
def test_onnx_matches_torch_on_random_inputs(exported, stem: str) -> None:
    out, networks, files = exported
    cond = TINY_DENOISER["cond_dim"]
    for seed, (n_points, batch) in enumerate([(64, 1), (5, 4)]):
        args = example_inputs(stem, cond, n_points=n_points, batch=batch, seed=10 + seed)
        feed = {i["name"]: a.numpy() for i, a in zip(files[stem]["inputs"], args)}
        got = run_onnx(out / files[stem]["file"], feed)
        net = networks[{"encoder": "denoiser", "encoder_nosdf": "denoiser_nosdf"}.get(stem, stem)]
        with torch.no_grad():
            if stem.startswith("encoder"):
                ref = (net.encode(*args),)
            elif stem == "denoiser":
                ref = (net.step(*args),)
            elif stem == "denoiser_nosdf":
                ref = (net.step(args[0], None, args[1], args[2]),)
            else:
                ref = net(*args)
                ref = ref if isinstance(ref, tuple) else (ref,)
        assert len(got) == len(ref)
        for g, r in zip(got, ref):
            assert g.shape == tuple(r.shape)
            np.testing.assert_allclose(g, r.numpy(), atol=CHECK_TOLERANCE, rtol=0)


def test_sdf_export_matches_inside_and_outside_the_boxes() -> None:
    """Points far outside the training boxes take the clamp + gap path."""
    sdf = tiny_sdf(3)
    rng = np.random.default_rng(0)
    points = torch.from_numpy(rng.uniform(-2.0, 2.0, (300, 3)).astype(np.float32))
    quat = rng.standard_normal((N_LINKS, 4)).astype(np.float32)
    rot = torch.from_numpy(quat_to_rotation(quat))
    pos = torch.from_numpy(rng.uniform(-0.5, 0.5, (N_LINKS, 3)).astype(np.float32))
    with torch.no_grad():
        d_ref, g_ref = sdf(points, pos, rot)
        d_exp, g_exp = SdfExport(sdf)(points, pos, rot)
    np.testing.assert_allclose(d_exp.numpy(), d_ref.numpy(), atol=1e-5)
    np.testing.assert_allclose(g_exp.numpy(), g_ref.numpy(), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(g_ref.numpy(), axis=-1), 1.0, atol=1e-5)
    assert sdf_feature_vector(d_ref, g_ref).shape == (300, 4 * N_LINKS)


# --- the whole `cdm export` on checkpoints of tiny training runs ----------------------------
def write_tiny_checkpoints(out: Path) -> None:
    """OUT/{sdf,classifier,denoiser,denoiser_nosdf}/ckpt.pt + metrics, a few steps each."""
    from cdm_ros.model import checkpoint

    windows = synthetic_windows(240, 0)
    train, val = windows.split_by_trajectory(0.2, 0)
    norm = train.normalization()
    norm.save(out / "normalization.json")
    data = TrainData(train, val, norm, {"folder": "synthetic", "dataset_seed": None})
    sdf = tiny_sdf()
    checkpoint.save_atomic({"settings": {"part": "sdf", "seed": 0, "steps": 0, "hyper": {},
                                         "config": {"width": 16, "depth": 2, "n_freq": 3}},
                            "ema": sdf.state_dict()}, checkpoint.ckpt_path(out, "sdf"))
    classifier = ClassifierPart(data, 0, torch.device("cpu"), ClassifierConfig(hidden=(16,)),
                                batch=16)
    train_part(classifier, out, seed=0, steps=3, show_progress=False)

    class NoSurface:  # validation's surface distance is not under test here
        def signed_distance_base(self, points, pos, rot):
            return np.zeros((len(points), N_LINKS)), None, None

    for use_sdf in (True, False):
        part = DenoiserPart(data, NoiseSchedule.cosine(), sdf, NoSurface(), 0,
                            torch.device("cpu"),
                            config=DenoiserConfig(**TINY_DENOISER, use_sdf=use_sdf), batch=4)
        part.settings.val_windows_per_state = 2
        train_part(part, out, seed=0, steps=3, show_progress=False)


def test_cdm_export_writes_a_complete_models_folder(tmp_path: Path) -> None:
    ckpt, models = tmp_path / "run", tmp_path / "models"
    ckpt.mkdir()
    write_tiny_checkpoints(ckpt)
    args = type("Args", (), {"ckpt": ckpt, "out": models})()
    assert export_cli.run(args) == 0
    card = json.loads((models / "model_card.json").read_text())
    assert set(card["networks"]) == set(ALL_STEMS)
    for stem, entry in card["networks"].items():
        assert (models / entry["file"]).is_file()
        assert entry["inputs"] == io_specs(TINY_DENOISER["cond_dim"])[stem]["inputs"]
    assert Normalization.load(models / "normalization.json") == Normalization.load(
        ckpt / "normalization.json")
    schedule = card["schedule"]
    assert schedule["name"] == "cosine" and schedule["K"] == 1000
    assert {"beta_1", "beta_K", "alpha_bar_K"} <= set(schedule)
    assert card["sampler"]["steps"] == DDIM_STEPS and card["sampler"]["n_samples"] == N_SAMPLES
    assert len(card["sampler"]["timesteps"]) == DDIM_STEPS + len(DDIM_TAIL)
    assert card["sampler"]["tail"] == list(DDIM_TAIL)
    for part in ("sdf", "classifier", "denoiser", "denoiser_nosdf"):
        assert card["parts"][part]["params"] > 0
    for part in ("classifier", "denoiser", "denoiser_nosdf"):
        entry = card["parts"][part]
        assert entry["steps"] == 3 and entry["train_time_s"] >= 0
        assert entry["validation"]
    assert {f"m_rmse_{s}_cm" for s in CONTACT_STATES} <= set(
        card["parts"]["denoiser"]["validation"])
    assert card["parts"]["denoiser"]["params_step"] < card["parts"]["denoiser"]["params"]
    assert {"torch", "onnx", "onnxruntime", "opset"} <= set(card["versions"])
    assert card["versions"]["opset"] >= 17
    assert card["dataset"]["folder"] == "synthetic"
    surface = card["robot_surface"]
    assert surface["source"]["repository"] == "Kinovarobotics/ros2_kortex"
    assert surface["source"]["commit"] == "29dca91166ed"
    for key in ("mae_shell_mm", "mae_2cm_mm"):
        assert len(surface["sdf_error_mm"][key]) == 7 and surface["sdf_error_mm"]["mean"][key] > 0


def test_card_of_a_fine_tuned_part_counts_the_training_it_started_from(tmp_path: Path) -> None:
    first, tuned, models = tmp_path / "first", tmp_path / "tuned", tmp_path / "models"
    first.mkdir()
    write_tiny_checkpoints(first)
    tuned.mkdir()
    shutil.copy(first / "normalization.json", tuned / "normalization.json")
    windows = synthetic_windows(80, 1)
    train, val = windows.split_by_trajectory(0.2, 0)
    other = TrainData(train, val, Normalization.load(first / "normalization.json"),
                      {"folder": "onsets"})
    part = ClassifierPart(other, 0, torch.device("cpu"), ClassifierConfig(hidden=(16,)),
                          batch=16)
    train_part(part, tuned, seed=0, steps=2, show_progress=False, init_from=first)
    args = type("Args", (), {"ckpt": tuned, "out": models})()
    assert export_cli.run(args) == 0
    entry = json.loads((models / "model_card.json").read_text())["parts"]["classifier"]
    assert entry["steps"] == 2 and entry["config"]["data"]["folder"] == "onsets"
    assert entry["started_from"]["folder"] == str(first)
    assert entry["started_from"]["steps"] == 3
    assert entry["started_from"]["data"] == "synthetic"
