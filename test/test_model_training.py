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
    from cdm_ros.model import train_cli

    src = synthetic_windows(40, 3).arrays
    arrays = {k: src.get(k, np.zeros((40, 1), np.float32)) for k in SAMPLE_FIELDS}
    (tmp_path / "data").mkdir(exist_ok=True)
    write_shard(tmp_path / "data" / "shard_00000.npz", arrays, {"seed": 3})
    parser = argparse.ArgumentParser()
    train_cli.add_arguments(parser)
    return parser.parse_args(["--data", str(tmp_path / "data"), "--out", str(out),
                              "--init-from", str(init_from)])


def test_init_from_brings_its_normalization_and_refuses_another(tmp_path: Path) -> None:
    from cdm_ros.model.train_cli import load_train_data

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


# Recorded with the code before the shards were memory-mapped and training went
# distributed (commit 514d01d, torch 2.13 CPU, 1 thread): the update of 3 steps of each part
# on windows read from a dataset folder. The update (not the weights) is fingerprinted: a
# different batch or draw order flips signs of Adam's first steps (an O(1) change), while
# another CPU's float rounding moves it by far less than the tolerance.
RECORDED_UPDATES: dict[str, tuple[float, float]] = {
    "sdf": (0.313753647896192, -0.0001362836728731054),
    "classifier": (0.4499506135689444, -0.001517550121207023),
    "denoiser": (20.55061935332806, -0.3475310136284264),
}


def _update_fingerprint(before: dict, after: dict) -> tuple[float, float]:
    """(sum |delta|, sum delta * s) over the floating-point weights, s fixed +-1 signs."""
    keys = [k for k in sorted(before) if before[k].is_floating_point()]
    delta = torch.cat([(after[k].double() - before[k].double()).flatten() for k in keys])
    signs = torch.from_numpy(np.random.default_rng(0).choice([-1.0, 1.0], delta.numel()))
    return float(delta.abs().sum()), float((delta * signs).sum())


def _dataset_folder(tmp_path: Path, n: int = 200, cuts: tuple[int, ...] = (0, 120, 200),
                    seed: int = 9) -> Path:
    """Synthetic windows written as a dataset folder, one shard per [cuts[i], cuts[i+1])."""
    from cdm_ros.dataset.shards import SAMPLE_FIELDS, write_shard

    src = synthetic_windows(n, seed).arrays
    folder = tmp_path / "data"
    folder.mkdir()
    for i, (a, b) in enumerate(itertools.pairwise(cuts)):
        arrays = {k: src[k][a:b] if k in src else np.zeros((b - a, 1), np.float32)
                  for k in SAMPLE_FIELDS}
        write_shard(folder / f"shard_{i:05d}.npz", arrays, {"seed": seed})
    return folder


def _parts_on_a_dataset_folder(tmp_path: Path, read: str) -> list:
    from cdm_ros.model.data import WindowData

    train, val = WindowData.load(_dataset_folder(tmp_path), read).split_by_trajectory(0.1, 0)
    data = TrainData(train, val, train.normalization(), {"folder": "synthetic"})
    classifier = ClassifierPart(data, 0, CPU, ClassifierConfig(hidden=(32,)), batch=16)
    if read != "memory":  # the SDF part reads no windows
        return [classifier, denoiser_part(data)]
    sdf = SdfPart(robot_surface(), 0, CPU, width=16, n_freq=3, n_near=2000, n_far=500,
                  batch=64, n_held_out=100)
    sdf.validate = lambda model: {}
    return [sdf, classifier, denoiser_part(data)]


@pytest.mark.parametrize("read", ["memory", "mmap", "stream"])
def test_same_seed_same_update_as_before_distributed_training(read: str,
                                                              tmp_path: Path) -> None:
    got = {}
    for part in _parts_on_a_dataset_folder(tmp_path, read):
        before = {k: v.clone() for k, v in part.model.state_dict().items()}
        train_part(part, tmp_path / "out", seed=0, steps=3, show_progress=False)
        got[part.name] = _update_fingerprint(before, part.model.state_dict())
    for name, (total, signed) in RECORDED_UPDATES.items():
        if name in got:
            assert got[name][0] == pytest.approx(total, rel=1e-6), name
            assert abs(got[name][1] - signed) <= 1e-6 * total, name


def _same_windows(a, b) -> None:
    from cdm_ros.model.data import FIELDS

    assert len(a) == len(b) and a.summary() == b.summary()
    idx = np.random.default_rng(0).integers(0, len(a), 50)
    for k in FIELDS:
        np.testing.assert_array_equal(np.asarray(a.arrays[k]), np.asarray(b.arrays[k]))
        np.testing.assert_array_equal(a.arrays[k][idx], b.arrays[k][idx])


@pytest.mark.parametrize("read", ["mmap", "stream"])
def test_mapped_and_streamed_windows_equal_the_in_memory_ones(read: str, tmp_path: Path,
                                                              monkeypatch) -> None:
    from cdm_ros.model import data as data_module
    from cdm_ros.model.data import WindowData

    monkeypatch.setattr(data_module, "SCAN_CHUNK", 37)  # scans cross chunks and shards
    folder = _dataset_folder(tmp_path, 300, (0, 120, 121, 250, 300))
    mem, other = WindowData.load(folder, "memory"), WindowData.load(folder, read)
    _same_windows(mem, other)
    (train_m, val_m), (train_o, val_o) = (w.split_by_trajectory(0.2, 1) for w in (mem, other))
    _same_windows(train_m, train_o)
    _same_windows(val_m, val_o)
    assert train_m.normalization(3) == train_o.normalization(3)
    for world in (2, 3):
        shards = [train_o.shard(r, world) for r in range(world)]
        for rank, shard in enumerate(shards):
            _same_windows(train_m.shard(rank, world), shard)
        ids = np.concatenate([np.asarray(s.arrays["trajectory"]) for s in shards])
        np.testing.assert_array_equal(ids, np.asarray(train_m.arrays["trajectory"]))
    picked = np.sort(np.random.default_rng(2).choice(len(train_o), 40, replace=False))
    _same_windows(train_m.subset(picked), train_o.subset(picked))
    cp, cp_mem = other.arrays["contact_points"], mem.arrays["contact_points"]
    np.testing.assert_array_equal(cp[np.array([5, 1]), 0], cp_mem[[5, 1], 0])
    np.testing.assert_array_equal(cp[-1], cp_mem[-1])


def _rss_file_kb() -> int | None:
    status = Path("/proc/self/status")
    if not status.exists():
        return None
    for line in status.read_text().splitlines():
        if line.startswith("RssFile:"):
            return int(line.split()[1])
    return None


def test_streamed_reads_keep_nothing_mapped(tmp_path: Path) -> None:
    """Streaming is what bounds a process's memory whatever the dataset's size: reading
    rows all over the shards, many times, leaves none of their pages in this process's
    RSS (a mapped read would: the kernel counts touched mapped pages)."""
    from cdm_ros.model.data import WindowData

    if _rss_file_kb() is None:
        pytest.skip("no /proc/self/status")
    folder = _dataset_folder(tmp_path, 4000, (0, 1000, 2000, 3000, 4000))
    norm = WindowData.load(folder).normalization()
    windows = WindowData.load(folder, "stream")
    rng = np.random.default_rng(0)
    windows.global_features(rng.integers(0, len(windows), 64), norm)  # opens every shard
    before = _rss_file_kb()
    for _ in range(20):
        windows.global_features(rng.integers(0, len(windows), 1000), norm)
    # the shards' wrench fields are 12.5 MB; mapped reads ("mmap") measured 1.4 MB more
    # RSS here, streamed ones 0 (the margin is for code pages faulted in meanwhile)
    assert _rss_file_kb() - before < 512


def test_a_compressed_shard_is_refused_by_the_mapped_reader(tmp_path: Path) -> None:
    from cdm_ros.dataset.shards import SAMPLE_FIELDS, read_shard, shard_layout

    folder = _dataset_folder(tmp_path, 40, (0, 40))
    arrays, meta = read_shard(folder / "shard_00000.npz")
    squeezed = tmp_path / "squeezed.npz"
    np.savez_compressed(squeezed, meta=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(ValueError, match="compressed"):
        shard_layout(squeezed, tuple(SAMPLE_FIELDS))
