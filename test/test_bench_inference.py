"""`cdm bench`'s inference section: wall and CPU latency of the loop, refined and not."""

from __future__ import annotations

from cdm_ros.bench.inference import time_loop
from cdm_ros.dataset.generate import trajectory_rng
from cdm_ros.dataset.segments import TrajectoryGenerator
from cdm_ros.eval.experiments import TABLE3_ENDS, make_window
from cdm_ros.inference.engine import CDMEngine
from cdm_ros.inference.refinement import Refinement
from cdm_ros.robot.kinematics import Kinematics


def test_loop_reports_wall_and_cpu_latency_with_refinement_on_top() -> None:
    scenario, rec, w_hat = TrajectoryGenerator().simulate(trajectory_rng(1996, 0))
    second = scenario.contacts[1].start_step if len(scenario.contacts) > 1 else None
    kin = Kinematics()
    windows = [make_window(rec, w_hat, int(e), second, kin) for e in TABLE3_ENDS[:3]]
    result = time_loop(CDMEngine(seed=0), Refinement(), windows, n=6, warmup=1,
                       trajectory_windows=3)
    assert set(result) == {"inference_ms", "inference_refined_ms", "inference_cpu_ms",
                           "inference_refined_cpu_ms"}
    for key, stats in result.items():
        assert stats["n"] == 6 and 0.0 < stats["p50"] <= stats["p99"], key
    # refinement comes on top of the same inference: in the thread's CPU time, which a
    # busy machine's preemption does not stretch (wall times of 6 runs it can reorder);
    # CPU time cannot exceed wall time
    assert result["inference_refined_cpu_ms"]["mean"] > result["inference_cpu_ms"]["mean"]
    for wall, cpu in (("inference_ms", "inference_cpu_ms"),
                      ("inference_refined_ms", "inference_refined_cpu_ms")):
        assert result[cpu]["mean"] <= result[wall]["mean"] * 1.02 + 0.05
