"""`cdm dataset`: shards are valid, deterministic, atomic and resumable."""

from __future__ import annotations

import os

import numpy as np
import pytest

from cdm_ros.constants import STATE_SINGLE, STATE_STEADY_DUAL, STATE_TRANS_DUAL, WINDOW_STEPS
from cdm_ros.dataset.generate import generate_dataset, make_shard, plan_shards
from cdm_ros.dataset.segments import contact_state, window_ends
from cdm_ros.dataset.shards import (
    is_valid_shard,
    list_shards,
    read_shard,
    shard_path,
    write_shard,
)
from cdm_ros.dataset.validate import DatasetError, validate_dataset
from cdm_ros.sim.world import parse_world_mix, world_of_trajectory

N_TRAJ = 200


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    manifest = generate_dataset(out, N_TRAJ, seed=5, workers=2, per_shard=50, progress=False)
    return out, manifest


def test_generated_dataset_passes_the_validator(dataset):
    out, manifest = dataset
    report = validate_dataset(out)
    assert report["samples"] == manifest["samples"] > 6 * N_TRAJ
    counts = report["samples_per_state"]
    assert counts == manifest["samples_per_state"]
    assert all(counts[s] > 0 for s in ("single", "trans_dual", "steady_dual"))
    # About 3/8 of windows end before the second onset, plus the single-only trajectories.
    assert 0.35 < counts["single"] / report["samples"] < 0.65


def test_window_segmentation_and_labels():
    rng = np.random.default_rng(0)
    ends = window_ends(rng)
    strides = np.diff(ends)
    assert ends[0] >= WINDOW_STEPS - 1 and ends[-1] <= 299
    assert np.all((strides >= 15) & (strides <= 45))
    assert contact_state(149, 150) == STATE_SINGLE
    assert contact_state(150, 150) == STATE_TRANS_DUAL
    assert contact_state(208, 150) == STATE_TRANS_DUAL
    assert contact_state(209, 150) == STATE_STEADY_DUAL
    assert contact_state(299, None) == STATE_SINGLE


def test_same_seed_gives_the_same_samples_whatever_the_sharding(dataset, tmp_path):
    out, _ = dataset
    make_shard(str(tmp_path), 0, 5, 50, 10)  # trajectories 50..59 as their own shard
    mine, _ = read_shard(shard_path(tmp_path, 0))
    theirs, _ = read_shard(shard_path(out, 1))  # trajectories 50..99
    sel = theirs["trajectory"] < 60
    for key in mine:
        assert np.array_equal(mine[key], theirs[key][sel], equal_nan=True), key


def test_killed_write_leaves_nothing_that_reads_as_a_shard(dataset, tmp_path):
    out, _ = dataset
    good = shard_path(out, 0).read_bytes()
    truncated = shard_path(tmp_path, 0)
    truncated.write_bytes(good[: len(good) // 2])
    assert not is_valid_shard(truncated)
    (tmp_path / "shard_00001.npz.tmp").write_bytes(good)
    assert list_shards(tmp_path) == [truncated]  # a .tmp is never listed


def test_resume_skips_finished_shards_and_redoes_broken_ones(dataset):
    out, manifest = dataset
    finished = shard_path(out, 0)
    broken = shard_path(out, 2)
    mtime = finished.stat().st_mtime_ns
    broken.write_bytes(b"not a shard")
    again = generate_dataset(out, N_TRAJ, seed=5, workers=1, per_shard=50, progress=False)
    assert again["generated_trajectories"] == 50  # only the broken shard
    assert finished.stat().st_mtime_ns == mtime
    assert again["samples"] == manifest["samples"]


def test_other_seed_in_the_same_folder_is_refused(dataset):
    out, _ = dataset
    with pytest.raises(ValueError, match="seed"):
        generate_dataset(out, N_TRAJ, seed=6, workers=1, per_shard=50, progress=False)


def test_validator_rejects_a_tampered_shard(dataset, tmp_path):
    out, _ = dataset
    arrays, meta = read_shard(shard_path(out, 0))
    arrays["contact_points"][0, 0] += 0.01  # 1 cm off the surface
    arrays["first_contact"][0] += 0.01
    write_shard(shard_path(tmp_path, 0), arrays, meta)
    with pytest.raises(DatasetError, match=r"off link|eq\. \(1\)"):
        validate_dataset(tmp_path)


def test_plan_covers_every_trajectory_once():
    plan = plan_shards(1001, 250)
    assert [c for _, _, c in plan] == [250, 250, 250, 250, 1]
    assert plan[-1][1] == 1000
    assert os.cpu_count() >= 1


def test_ray_engine_writes_the_same_shards_as_the_process_pool(dataset, tmp_path):
    pytest.importorskip("ray")
    out, _ = dataset
    generate_dataset(tmp_path, 100, seed=5, per_shard=50, engine="ray", progress=False)
    for index in (0, 1):
        mine, _ = read_shard(shard_path(tmp_path, index))
        theirs, _ = read_shard(shard_path(out, index))
        assert all(np.array_equal(mine[k], theirs[k], equal_nan=True) for k in mine)


def test_onset_dataset_holds_windows_in_which_the_contact_begins(tmp_path):
    """--onset-fraction 1: contact 1 begins within the first 60 steps of every trajectory;
    windows ending before it are dropped, windows straddling it are single-contact
    samples with their onset step, and the dataset still passes the validator."""
    manifest = generate_dataset(tmp_path, 20, seed=7, workers=1, per_shard=10,
                                progress=False, onset_fraction=1.0)
    assert manifest["onset_fraction"] == 1.0
    arrays, meta = read_shard(shard_path(tmp_path, 0))
    assert meta["onset_fraction"] == 1.0
    onset, step = arrays["onset_step"].astype(int), arrays["step"].astype(int)
    assert np.all(arrays["n_contacts"] >= 1) and np.all(step >= onset)
    first = arrays["state"] != STATE_TRANS_DUAL
    first &= arrays["n_contacts"] == 1
    assert np.all((onset[first] >= 1) & (onset[first] <= WINDOW_STEPS))
    straddling = first & (step - onset < WINDOW_STEPS - 1)
    assert straddling.sum() >= 5  # windows whose first samples are contact-free
    validate_dataset(tmp_path)
    with pytest.raises(ValueError, match="onset fraction"):  # resume must match it
        generate_dataset(tmp_path, 20, seed=7, workers=1, per_shard=10, progress=False)


def test_default_dataset_records_onsets_at_0_and_150(dataset):
    out, manifest = dataset
    arrays, _ = read_shard(shard_path(out, 0))
    assert manifest["onset_fraction"] == 0.0
    expected = np.where(arrays["step"] >= 150, 150, 0)
    expected = np.where(arrays["n_contacts"] == 2, expected, 0)
    assert np.array_equal(arrays["onset_step"], expected)


def test_shards_without_onset_steps_still_read(dataset, tmp_path):
    """Datasets written before `onset_step` was recorded keep loading."""
    out, _ = dataset
    arrays, meta = read_shard(shard_path(out, 0))
    del arrays["onset_step"]
    write_shard(shard_path(tmp_path, 0), arrays, meta)
    back, _ = read_shard(shard_path(tmp_path, 0))
    assert "onset_step" not in back and len(back["state"]) == len(arrays["state"])
    validate_dataset(tmp_path)


def test_a_world_is_recorded_and_another_world_in_the_same_folder_is_refused(tmp_path):
    manifest = generate_dataset(tmp_path / "w", trajectories=2, seed=3, workers=1,
                                per_shard=2, progress=False, world="varying_force")
    assert manifest["world"] == "varying_force"
    with pytest.raises(ValueError, match="world varying_force"):
        generate_dataset(tmp_path / "w", trajectories=2, seed=3, workers=1, per_shard=2,
                         progress=False)


def test_a_world_mix_dataset_holds_each_trajectory_as_its_world_alone_gives_it(tmp_path):
    mix = "clean:1,varying_force:1"
    manifest = generate_dataset(tmp_path / "mix", trajectories=6, seed=5, workers=1,
                                per_shard=3, progress=False, world=mix)
    assert manifest["world"] == mix and sum(manifest["trajectories_per_world"].values()) == 6
    arrays, _ = read_shard(shard_path(tmp_path / "mix", 0))
    j = next(j for j in range(3) if world_of_trajectory(parse_world_mix(mix), 5, j)
             == "varying_force")
    (tmp_path / "alone").mkdir()
    alone = make_shard(str(tmp_path / "alone"), 0, 5, j, 1, world="varying_force")
    single, _ = read_shard(shard_path(tmp_path / "alone", 0))
    rows = arrays["trajectory"] == j
    assert sum(alone.values()) == rows.sum()
    np.testing.assert_array_equal(arrays["wrench"][rows], single["wrench"])
