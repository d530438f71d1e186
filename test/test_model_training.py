"""Training (cdm_ros/model/train.py, parts.py): losses decrease, a resumed run equals an
uninterrupted one, the same seed gives the same weights, time budgets stop cleanly.

Tiny networks on a few hundred windows made on the fly (random values with the
dataset's layout; `test_model_export.synthetic_windows`), a few steps each.
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from test_model_fixtures import TINY_DENOISER, one_torch_thread, synthetic_windows, tiny_sdf

from cdm_ros.diffusion import NoiseSchedule
from cdm_ros.model.classifier import ClassifierConfig
from cdm_ros.model.denoiser import DenoiserConfig
from cdm_ros.model.parts import ClassifierPart, DenoiserPart, SdfPart, TrainData
from cdm_ros.model.train import Hyper, lr_factor, train_part
from cdm_ros.observation import Normalization
from cdm_ros.robot.surface import robot_surface

pytestmark = pytest.mark.usefixtures(one_torch_thread.__name__)

CPU = torch.device("cpu")


@pytest.fixture(scope="module")
def data() -> TrainData:
    train, val = synthetic_windows(400, 1).split_by_trajectory(0.1, 0)
    return TrainData(train, val, train.normalization(), {"folder": "synthetic"})


def denoiser_part(data: TrainData, seed: int = 0, batch: int = 8,
                  validate: bool = False) -> DenoiserPart:
    """A tiny denoiser part; validate=False skips the (slow) sampling validation."""
    part = DenoiserPart(data, NoiseSchedule.cosine(), tiny_sdf(), robot_surface(), seed, CPU,
                        config=DenoiserConfig(**TINY_DENOISER), batch=batch)
    part.settings.points_per_window = 4
    part.settings.val_windows_per_state = 2
    part.hyper.warmup_steps = 5
    if not validate:
        part.validate = lambda model: {}
    return part


def fixed_batch_loss(part, seed: int = 123) -> float:
    with torch.no_grad():
        return float(np.mean([float(part.loss(np.random.default_rng([seed, i])))
                              for i in range(4)]))


def states(out: Path, part: str) -> dict:
    ckpt = torch.load(out / part / "ckpt.pt", weights_only=False)
    return {"model": ckpt["model"], "ema": ckpt["ema"]}


def assert_same_weights(a: dict, b: dict) -> None:
    for which in ("model", "ema"):
        assert a[which].keys() == b[which].keys()
        for key in a[which]:
            assert torch.equal(a[which][key], b[which][key]), f"{which}.{key} differs"


def test_denoiser_loss_decreases(data: TrainData, tmp_path: Path) -> None:
    part = denoiser_part(data, batch=32, validate=True)
    part.hyper.lr = 3e-3
    before = fixed_batch_loss(part)
    result = train_part(part, tmp_path, seed=0, steps=50, show_progress=False)
    assert fixed_batch_loss(part) < 0.9 * before
    assert result["steps"] == 50 and result["validation"]["windows"] > 0
    saved = json.loads((tmp_path / "denoiser" / "metrics.json").read_text())
    assert saved["steps"] == 50 and saved["train_time_s"] > 0
    assert "m_rmse_single_cm" in saved["validation"]


def test_classifier_loss_decreases(data: TrainData, tmp_path: Path) -> None:
    part = ClassifierPart(data, 0, CPU, ClassifierConfig(hidden=(32,)), batch=64)
    before = fixed_batch_loss(part)
    train_part(part, tmp_path, seed=0, steps=60, show_progress=False)
    assert fixed_batch_loss(part) < before


def test_sdf_loss_decreases(tmp_path: Path) -> None:
    part = SdfPart(robot_surface(), 0, CPU, width=16, n_freq=3, n_near=2000, n_far=500,
                   batch=256, n_held_out=1000)
    before = fixed_batch_loss(part)
    result = train_part(part, tmp_path, seed=0, steps=60, show_progress=False)
    assert fixed_batch_loss(part) < 0.7 * before
    assert len(result["validation"]["per_link"]) == 7


def test_resume_gives_the_uninterrupted_result(data: TrainData, tmp_path: Path) -> None:
    train_part(denoiser_part(data), tmp_path / "straight", seed=0, steps=12,
               show_progress=False)
    stopped = train_part(denoiser_part(data), tmp_path / "resumed", seed=0, steps=12,
                         stop_at=5, show_progress=False)
    assert stopped["step"] == 5
    assert not (tmp_path / "resumed" / "denoiser" / "metrics.json").exists()
    resumed = train_part(denoiser_part(data), tmp_path / "resumed", seed=0, steps=12,
                         show_progress=False)
    assert resumed["steps"] == 12
    assert_same_weights(states(tmp_path / "straight", "denoiser"),
                        states(tmp_path / "resumed", "denoiser"))


def test_same_seed_same_weights(data: TrainData, tmp_path: Path) -> None:
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        train_part(denoiser_part(data, seed), tmp_path / name, seed=seed, steps=6,
                   show_progress=False)
    a, b, c = (states(tmp_path / n, "denoiser") for n in "abc")
    assert_same_weights(a, b)
    assert not torch.equal(a["model"]["out_proj.weight"], c["model"]["out_proj.weight"])


def test_resume_with_other_settings_is_refused(data: TrainData, tmp_path: Path) -> None:
    train_part(denoiser_part(data), tmp_path, seed=0, steps=2, show_progress=False)
    with pytest.raises(RuntimeError, match="other settings"):
        train_part(denoiser_part(data, batch=4), tmp_path, seed=0, steps=2,
                   show_progress=False)


def test_time_budget_stops_cleanly(data: TrainData, tmp_path: Path) -> None:
    result = train_part(denoiser_part(data), tmp_path, seed=0, minutes=0.02,
                        show_progress=False)
    assert result["steps"] > 0 and result["planned_steps"] is not None
    assert result["train_time_s"] < 0.02 * 60 + 5
    assert (tmp_path / "denoiser" / "ckpt.pt").exists()
    again = train_part(denoiser_part(data), tmp_path, seed=0, minutes=0.02,
                       show_progress=False)
    assert again["steps"] == result["steps"]  # a finished part is not trained further


def test_lr_schedule_warms_up_then_decays() -> None:
    h = Hyper(lr=1.0, batch=1, steps=100, warmup_steps=10, final_lr_fraction=0.1)
    lrs = [lr_factor(s, 100, h) for s in range(100)]
    assert lrs[0] == pytest.approx(0.1) and lrs[9] == pytest.approx(1.0)
    assert all(a >= b for a, b in itertools.pairwise(lrs[10:]))
    assert lr_factor(100, 100, h) == pytest.approx(0.1)
    assert lr_factor(20, 100, h, time_fraction=1.0) == pytest.approx(0.1)


def test_init_from_starts_a_fresh_run_at_the_finished_runs_ema(data: TrainData,
                                                              tmp_path: Path) -> None:
    train_part(denoiser_part(data), tmp_path / "first", seed=0, steps=6, show_progress=False)
    first = states(tmp_path / "first", "denoiser")
    stopped = train_part(denoiser_part(data), tmp_path / "longer", seed=0, steps=20,
                         stop_at=0, show_progress=False, init_from=tmp_path / "first")
    assert stopped["step"] == 0
    started = states(tmp_path / "longer", "denoiser")
    assert_same_weights({"model": first["ema"], "ema": first["ema"]}, started)
    # a resume must name the same starting point
    with pytest.raises(RuntimeError, match="other settings"):
        train_part(denoiser_part(data), tmp_path / "longer", seed=0, steps=20,
                   show_progress=False)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train_part(denoiser_part(data), tmp_path / "third", seed=0, steps=2,
                   show_progress=False, init_from=tmp_path / "missing")


def test_init_from_a_run_on_other_data_fine_tunes(data: TrainData, tmp_path: Path) -> None:
    train_part(denoiser_part(data), tmp_path / "first", seed=0, steps=4, show_progress=False)
    other = TrainData(data.train, data.val, data.norm, {"folder": "another dataset"})
    tuned = train_part(denoiser_part(other), tmp_path / "tuned", seed=0, steps=2,
                       show_progress=False, init_from=tmp_path / "first")
    assert tuned["steps"] == 2


def _train_args(tmp_path: Path, out: Path, init_from: Path) -> argparse.Namespace:
    from cdm_ros.dataset.shards import SAMPLE_FIELDS, write_shard
    from cdm_ros.model import cli_train

    src = synthetic_windows(40, 3).arrays
    arrays = {k: src.get(k, np.zeros((40, 1), np.float32)) for k in SAMPLE_FIELDS}
    (tmp_path / "data").mkdir(exist_ok=True)
    write_shard(tmp_path / "data" / "shard_00000.npz", arrays, {"seed": 3})
    parser = argparse.ArgumentParser()
    cli_train.add_arguments(parser)
    return parser.parse_args(["--data", str(tmp_path / "data"), "--out", str(out),
                              "--init-from", str(init_from)])


def test_init_from_brings_its_normalization_and_refuses_another(tmp_path: Path) -> None:
    from cdm_ros.model.cli_train import load_train_data

    started = tmp_path / "started"
    started.mkdir()
    theirs = Normalization([0.5] * 13, [2.0] * 13, [0.0, 0.0, 0.4], 0.2)
    theirs.save(started / "normalization.json")
    loaded = load_train_data(_train_args(tmp_path, tmp_path / "tuned", started))
    assert loaded.norm == theirs  # not this data's own statistics
    assert Normalization.load(tmp_path / "tuned" / "normalization.json") == theirs
    mine = tmp_path / "mine"
    mine.mkdir()
    Normalization([0.0] * 13, [1.0] * 13, [0.0, 0.0, 0.4], 0.2).save(mine / "normalization.json")
    with pytest.raises(SystemExit, match="normalisation"):
        load_train_data(_train_args(tmp_path, mine, started))
