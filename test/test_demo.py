"""`cdm demo`: arguments, and a node that cannot start (bad model folder) is reported.

The closed loop itself (the same `Pipeline`) runs in test_integration_nodes.py.
"""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from cdm_ros import demo


def test_arguments_and_defaults() -> None:
    parser = argparse.ArgumentParser()
    demo.add_arguments(parser)
    args = parser.parse_args([])
    assert args.duration == 30.0 and args.bag is None and args.seed == 0
    assert args.real_time_factor is None
    assert demo.DEFAULT_REAL_TIME_FACTOR == 1.0
    args = parser.parse_args(["--duration", "5", "--bag", "b", "--seed", "3",
                              "--real-time-factor", "0.25"])
    assert (args.duration, args.bag, args.seed, args.real_time_factor) == (5.0, "b", 3, 0.25)
    args = parser.parse_args(["--cdm-param", "refine_min_s:=0.003", "--cdm-param",
                              "pair_search:=0", "--cpu-hogs", "4"])
    assert args.cdm_param == ["refine_min_s:=0.003", "pair_search:=0"] and args.cpu_hogs == 4
    cfg = demo.PipelineConfig(bag=demo.Path("/tmp/x/run1"))
    assert cfg.aux == demo.Path("/tmp/x/run1.logs")
    pipeline = demo.Pipeline(cfg)
    assert [p.name for p in pipeline.nodes] == ["recorder", "dob", "cdm", "qp_checker",
                                                "sim_driver"]
    assert "wait_for_subscribers:=3" in " ".join(pipeline.sim.command())


def test_demo_reports_a_node_that_cannot_start(tmp_path) -> None:
    empty = tmp_path / "no_models"
    empty.mkdir()
    bag = tmp_path / "bag"
    proc = subprocess.run(
        [sys.executable, "-m", "cdm_ros.cli", "demo", "--duration", "1", "--bag", str(bag),
         "--model-dir", str(empty)], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "cdm demo: pipeline stages in this checkout" in proc.stdout
    assert "startup failed: exited during startup: cdm" in proc.stdout
    assert f"{empty / 'model_card.json'}: missing" in proc.stdout
    left = subprocess.run(["pgrep", "-f", f"bag:={bag}"], capture_output=True, text=True)
    assert left.returncode == 1, f"processes left running: {left.stdout}"


def test_resident_memory_of_a_live_process_and_its_growth() -> None:
    import os

    mb = demo.resident_mb(os.getpid())
    assert mb is not None and 10.0 < mb < 100_000.0
    assert demo.resident_mb(2**22 + 12345) is None  # no such process
    samples = [(0.0, 50.0), (29.0, 80.0), (30.0, 100.0), (60.0, 101.0), (90.0, 102.0)]
    assert demo.memory_growth(samples, warmup_s=30.0) == (100.0, 102.0, 2.0)
    assert demo.memory_growth(samples[:2], warmup_s=30.0) is None


def test_a_cdm_param_without_its_value_is_refused_before_anything_starts(tmp_path) -> None:
    parser = argparse.ArgumentParser()
    demo.add_arguments(parser)
    args = parser.parse_args(["--bag", str(tmp_path / "b"), "--cdm-param", "refine_min_s"])
    assert demo.run(args) == 2
    assert not (tmp_path / "b").exists()


def test_composed_pipelines_run_the_estimators_in_one_process(tmp_path) -> None:
    """dob_cdm: composed_node (dob + cdm) and qp_checker_node; dob_cdm_qp: composed_node
    --qp-checker alone. Each node inside gets its parameters (its count file among them)
    in its own section of a parameter file; the simulator waits for one subscriber fewer
    (cdm_node takes no /joint_states), and so does the startup graph."""
    from ruamel.yaml import YAML

    for composition, processes, inside in (
            ("dob_cdm", ["recorder", "composed", "qp_checker", "sim_driver"], ["dob", "cdm"]),
            ("dob_cdm_qp", ["recorder", "composed", "sim_driver"],
             ["dob", "cdm", "qp_checker"])):
        cfg = demo.PipelineConfig(bag=tmp_path / composition, composition=composition,
                                  extra={"cdm": {"refine_min_s": "0.003"}})
        pipeline = demo.Pipeline(cfg)
        assert [p.name for p in pipeline.nodes] == processes
        composed = pipeline.process("composed")
        cmd = composed.command()
        assert cmd[:3] == [demo.sys.executable, "-m", "cdm_ros.nodes.composed_node"]
        assert ("--qp-checker" in cmd) == ("qp_checker" in inside)
        sections = YAML(typ="safe").load(demo.Path(cmd[cmd.index("--params-file") + 1]))
        assert sorted(sections) == sorted(inside)
        for name in inside:
            params = sections[name]["ros__parameters"]
            assert params["count_file"] == str(cfg.aux / "counts" / f"{name}.json")
        cdm = sections["cdm"]["ros__parameters"]
        assert cdm["refine_min_s"] == 0.003 and cdm["refine"] is True
        assert "wait_for_subscribers:=2" in " ".join(pipeline.sim.command())
        graph = dict((t, subs) for t, subs, _ in demo.ready_graph(composition))
        assert graph["/joint_states"] == 2 and graph["/external_joint_torque"] == 1
        assert graph["/contact_samples"] == 2
    with pytest.raises(ValueError, match="composition"):
        demo.Pipeline(demo.PipelineConfig(bag=tmp_path / "x", composition="everything"))
