"""`cdm dataset`: shards are valid, deterministic, atomic and resumable."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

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


# Per-field (sum, sum of |x|) over trajectories 0..2 of two small datasets, recorded from
# the shards `cdm dataset` wrote before the generator was sped up (issue 19, item 3):
# the data must not change with the code's speed. Integer fields: their sum, exactly.
_RECORDED_FINGERPRINTS = {
    (11, "clean", 0.0): {
        "contact_forces": (-125.97846007347107, 562.4377591609955), "contact_links": 83,
        "contact_normals": (4.115115851163864, 43.27368240058422),
        "contact_points": (19.639938453270588, 24.84998824255308),
        "first_contact": (18.170351218432188, 23.37349607422948),
        "link_pos": (99.97641385928728, 119.57475599902682),
        "link_quat": (33.1004629641684, 282.1336130659183), "n_contacts": 29,
        "onset_step": 600, "q": (30.95988511829637, 277.4649196884129), "state": 6,
        "step": 4371, "trajectory": 26, "wrench": (-4861.466909202398, 57731.80929338843),
        "wrench_true": (-97.9271807000041, 989.8973113968968),
    },
    (12, "clean:1,all_gaps:1", 0.3): {
        "contact_forces": (-125.05543501675129, 896.4800416380167), "contact_links": 140,
        "contact_normals": (14.223253902047873, 58.48501417413354),
        "contact_points": (23.603399666957557, 28.558275046758354),
        "first_contact": (13.158698175102472, 14.187984738498926),
        "link_pos": (88.95005304994993, 114.79506458365358),
        "link_quat": (88.17992415267508, 287.55393205594737), "n_contacts": 40,
        "onset_step": 2307, "q": (-43.64915079809725, 203.69255174137652), "state": 24,
        "step": 4363, "trajectory": 25, "wrench": (-4610.027670725769, 67173.56710449573),
        "wrench_true": (-153.3152110669762, 1231.636168781668),
    },
}


@pytest.mark.parametrize("settings", list(_RECORDED_FINGERPRINTS), ids=str)
def test_shards_hold_the_recorded_samples(settings, tmp_path):
    """Trajectories 0..2 (the clean world; a clean/all_gaps mix with onsets) give the
    samples recorded before the generator was sped up. rtol 1e-6 leaves room for another
    platform's last-bit rounding in float32 fields, not for any change of the data."""
    seed, world, onset = settings
    make_shard(str(tmp_path), 0, seed, 0, 3, onset_fraction=onset, world=world)
    arrays, _ = read_shard(shard_path(tmp_path, 0))
    assert set(arrays) == set(_RECORDED_FINGERPRINTS[settings])
    for key, want in _RECORDED_FINGERPRINTS[settings].items():
        x = arrays[key]
        if x.dtype.kind == "f":
            got = (np.nansum(x.astype(np.float64)), np.nansum(np.abs(x.astype(np.float64))))
            np.testing.assert_allclose(got, want, rtol=1e-6, err_msg=key)
        else:
            assert int(x.astype(np.int64).sum()) == want, key


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_ray_node(args: list[str], log: Path, env: dict) -> subprocess.Popen:
    """`ray start --block ...` in its own process group; returns once the node is up."""
    ray_cli = Path(sys.executable).with_name("ray")
    proc = subprocess.Popen([str(ray_cli), "start", "--block", "--num-cpus=1",
                             "--object-store-memory=100000000", "--disable-usage-stats",
                             *args], stdout=log.open("w"), stderr=subprocess.STDOUT,
                            env=env, start_new_session=True)
    deadline = time.monotonic() + 40
    while "Ray runtime started" not in log.read_text():
        if proc.poll() is not None or time.monotonic() > deadline:
            _stop_ray_node(proc)
            pytest.fail(f"ray start failed:\n{log.read_text()[-2000:]}")
        time.sleep(0.2)
    return proc


def _stop_ray_node(proc: subprocess.Popen) -> None:
    """SIGTERM the node's process group (the raylet, GCS and workers it started), then
    SIGKILL what is left after a few seconds (a head drains for up to 30 s)."""
    for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait)
        except subprocess.TimeoutExpired:
            continue
    try:  # the node's children may outlive its `ray start` process
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def test_cdm_dataset_on_a_two_node_ray_cluster_writes_the_process_pools_shards(
        dataset, tmp_path):
    """A local cluster as a real one is run: `ray start --head` and a second node
    (`ray start --address`) on this machine, then `cdm dataset --engine ray` as a client
    of it (RAY_ADDRESS). Its shards equal the process pool's, to the bit."""
    pytest.importorskip("ray")
    if not Path(sys.executable).with_name("ray").exists():
        pytest.skip("the `ray` command is not installed beside this Python")
    out, _ = dataset
    # A throwaway cluster on this machine: no auth token to hand around, no usage stats.
    env = {**os.environ, "RAY_AUTH_MODE": "disabled", "RAY_USAGE_STATS_ENABLED": "0"}
    head_log, worker_log = tmp_path / "head.log", tmp_path / "worker.log"
    # Ray's socket paths must stay under 108 bytes: a short folder, not pytest's tmp_path.
    ray_tmp = tempfile.TemporaryDirectory(prefix="cdm_ray_")
    head = _start_ray_node(["--head", f"--port={_free_port()}", "--include-dashboard=false",
                            f"--temp-dir={ray_tmp.name}"], head_log, env)
    worker = None
    try:
        address = re.search(r"ray start --address='([^']+)'", head_log.read_text()).group(1)
        worker = _start_ray_node([f"--address={address}"], worker_log, env)
        env["RAY_ADDRESS"] = address
        nodes = subprocess.run(
            [sys.executable, "-c", "import ray; ray.init(); "
             "print(sum(n['Alive'] for n in ray.nodes()))"],
            env=env, capture_output=True, text=True, timeout=60)
        assert nodes.stdout.strip().splitlines()[-1] == "2", nodes.stderr[-2000:]
        run = subprocess.run(
            [sys.executable, "-m", "cdm_ros.cli", "dataset", "--trajectories", "100",
             "--seed", "5", "--shard-trajectories", "50", "--engine", "ray",
             "--out", str(tmp_path / "ray_ds")],
            env=env, capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, run.stderr[-2000:]
    finally:
        if worker is not None:
            _stop_ray_node(worker)
        _stop_ray_node(head)
        ray_tmp.cleanup()
    assert json.loads(run.stdout)["engine"] == "ray"
    for index in (0, 1):
        mine, _ = read_shard(shard_path(tmp_path / "ray_ds", index))
        theirs, _ = read_shard(shard_path(out, index))
        assert set(mine) == set(theirs)
        for key in mine:
            assert np.array_equal(mine[key], theirs[key], equal_nan=True), key
