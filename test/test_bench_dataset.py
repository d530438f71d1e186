"""The "dataset" section of `cdm bench` (cdm_ros/bench/dataset.py): its keys and sums."""

from __future__ import annotations

from cdm_ros.bench.cli import SECTIONS
from cdm_ros.bench.dataset import run_bench


def test_dataset_section_times_each_stage_and_projects_the_papers_dataset() -> None:
    assert SECTIONS["dataset"] == "cdm_ros.bench.dataset:run_bench"
    out = run_bench(repeats=4)["dataset"]
    stages = out["ms_per_trajectory_by_stage"]
    assert set(stages) == {"scenario", "simulation", "observer", "segmentation"}
    assert all(v >= 0.0 for v in stages.values()) and stages["simulation"] > 0.0
    rate = out["trajectories_per_s_per_core"]
    assert rate > 0 and abs(1e3 / out["ms_per_trajectory"] - rate) <= 0.05 * rate + 0.1
    assert out["trajectories_timed"] == 4 and out["disk_gb_per_million_trajectories"] > 0
    hours = out["paper_dataset_hours"]
    assert hours["64_cores"] > 0 and len(hours) == 2
