"""`cdm bench` section `pipeline`: every process of the live loop gets a CPU share."""

from __future__ import annotations

import os

import pytest

from cdm_ros.bench.cli import SECTIONS
from cdm_ros.bench.pipeline import _cpu_s, measure
from cdm_ros.bench.timing import reference_workload
from cdm_ros.nodes.testing import find_models


def test_the_section_is_registered_and_the_reference_is_a_positive_time() -> None:
    assert SECTIONS["pipeline"] == "cdm_ros.bench.pipeline:run_bench"
    assert reference_workload() > 0
    assert _cpu_s(os.getpid()) > 0


def test_every_process_of_the_pipeline_is_measured() -> None:
    folder, why_not = find_models()
    if folder is None:
        pytest.skip(why_not)
    out = measure(real_time_factor=0.25, window_s=1.0, model_dir=folder)
    names = {"recorder", "dob", "cdm", "qp_checker", "sim_driver"}
    assert set(out["core_share"]) == names == set(out["core_share_at_1khz"])
    assert all(v > 0 for v in out["core_share"].values())  # each one worked
    assert out["core_share_at_1khz"]["dob"] == pytest.approx(  # both rounded to 1e-3
        out["core_share"]["dob"] / 0.25, abs=3e-3)


def test_a_composed_pipeline_is_measured_as_one_process() -> None:
    folder, why_not = find_models()
    if folder is None:
        pytest.skip(why_not)
    out = measure(real_time_factor=0.25, window_s=1.0, model_dir=folder,
                  composition="dob_cdm")
    assert out["composition"] == "dob_cdm"
    assert set(out["core_share"]) == {"recorder", "composed", "qp_checker", "sim_driver"}
    assert all(v > 0 for v in out["core_share"].values())
