"""`cdm calibrate`: the simulator's sensor sigmas from a simulator recording (no truth)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from ruamel.yaml import YAML
from sim_bag import write_sim_bag

from cdm_ros import cli
from cdm_ros.bag.calibrate import _dilate, runs
from cdm_ros.sim.sensors import DEFAULT_NOISE


@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory):
    """2 contact scenarios with 0.6 s rests between them (2.1 s at 1 kHz)."""
    return write_sim_bag(tmp_path_factory.mktemp("cal") / "bag", scenarios=2,
                         pause_s=0.6, truth=False)


def test_calibrate_recovers_the_simulators_noise(sim_bag, tmp_path, capsys) -> None:
    out_json, out_yaml = tmp_path / "cal.json", tmp_path / "cal.yaml"
    assert cli.main(["calibrate", str(sim_bag), "--json", str(out_json),
                     "--yaml", str(out_yaml)]) == 0
    cal = json.loads(out_json.read_text())
    assert set(cal) >= {"joint_torque_sigma", "base_force_sigma", "base_torque_sigma",
                        "base_ft_bias"}
    sigma = np.array(cal["joint_torque_sigma"])
    assert sigma.shape == (7,)
    np.testing.assert_allclose(sigma, DEFAULT_NOISE.joint_torque_nm, rtol=0.3)
    assert cal["base_force_sigma"] == pytest.approx(DEFAULT_NOISE.base_force_n, rel=0.3)
    assert cal["base_torque_sigma"] == pytest.approx(DEFAULT_NOISE.base_torque_nm, rel=0.3)
    bias = np.array(cal["base_ft_bias"])  # the simulated sensor has none
    assert bias.shape == (6,)
    assert np.all(np.abs(bias[:3]) < 0.1) and np.all(np.abs(bias[3:]) < 0.01)
    params = YAML(typ="safe").load(out_yaml.read_text())["cdm"]["ros__parameters"]
    assert params["joint_torque_noise_nm"] == pytest.approx(sigma.max(), rel=1e-4)
    assert params["base_force_noise_n"] == pytest.approx(cal["base_force_sigma"], rel=1e-4)
    assert params["base_torque_noise_nm"] == pytest.approx(cal["base_torque_sigma"],
                                                           rel=1e-4)
    from cdm_ros.nodes.cdm_node import PARAMS
    by_name = {p.name: p for p in PARAMS}
    for name, value in params.items():  # values the node accepts
        by_name[name].check(value)


def test_a_bag_always_in_contact_is_one_error_line(tmp_path, capsys) -> None:
    bag = write_sim_bag(tmp_path / "contact", scenarios=1, pause_s=0.0, truth=False)
    assert cli.main(["calibrate", str(bag)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"cdm calibrate: {bag}: no contact-free stretch")
    assert "Traceback" not in "\n".join(err)


def test_not_a_bag_is_one_error_line(tmp_path, capsys) -> None:
    assert cli.main(["calibrate", str(tmp_path / "nothing")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert "not a rosbag2 folder" in err[-1]


def test_runs_and_dilate() -> None:
    stamps = np.array([0, 1, 2, 10, 11]) * 1_000_000
    assert runs(stamps, 0.005) == [slice(0, 3), slice(3, 5)]
    mask = np.zeros(10, bool)
    mask[5] = True
    assert _dilate(mask, 2).nonzero()[0].tolist() == [3, 4, 5, 6, 7]
