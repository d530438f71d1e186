"""The nodes' parameters: the tables (types, ranges, one-line errors), the parameter file
and msg_conventions.md document every one, and over DDS the parameter services answer
(list, get, describe with ranges, a set of a read-only parameter refused)."""

from __future__ import annotations

import importlib
import math
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ruamel.yaml import YAML

from cdm_ros.nodes.common import COMMON, all_params
from cdm_ros.nodes.params import Param, ParameterError

ROOT = Path(__file__).resolve().parents[1]
NODE_MODULES = {
    "sim_driver": "cdm_ros.nodes.sim_driver_node",
    "dob": "cdm_ros.nodes.dob_node",
    "cdm": "cdm_ros.nodes.cdm_node",
    "qp_checker": "cdm_ros.nodes.qp_checker_node",
    "cdm_recorder": "cdm_ros.nodes.recorder_node",
}
"""Node name -> module (each has a PARAMS table and one node class using it)."""


def node_params(node: str) -> tuple[Param, ...]:
    module = importlib.import_module(NODE_MODULES[node])
    node_class = next(v for v in vars(module).values()
                      if isinstance(v, type) and getattr(v, "PARAMS", None) is module.PARAMS)
    return all_params(node_class)


# ----------------------------------------------------------------- the tables (no ROS)
def test_a_double_takes_an_integer_and_checks_its_range() -> None:
    period = Param("period_s", 0.016, "Inference period.", "s", 0.001, 1.0)
    assert period.check(1) == 1.0 and isinstance(period.check(1), float)
    assert period.check(0.001) == 0.001  # bounds are inclusive, as ROS's ranges
    for bad, got in ((5.0, "got 5.0 (a double)"), (0, "got 0.0 (a double)"),
                     (math.nan, "got nan"), ("abc", "got 'abc' (a string)"),
                     (True, "got True (a bool)")):
        with pytest.raises(ParameterError) as err:
            period.check(bad)
        assert str(err.value).startswith(
            "parameter 'period_s' expects a double in [0.001, 1] s, ") and got in str(err.value)
        assert "\n" not in str(err.value)


def test_integers_bools_strings_arrays() -> None:
    seed = Param("seed", 0, "Seed.", low=0, high=2**31 - 1)
    assert seed.check(7) == 7
    with pytest.raises(ParameterError, match=r"'seed' expects an integer in \[0, 2147483647\]"
                                             r", got 'abc' \(a string\)"):
        seed.check("abc")
    with pytest.raises(ParameterError, match=r"got 1\.5"):
        seed.check(1.5)  # a double is not silently truncated
    with pytest.raises(ParameterError, match="got False"):
        seed.check(False)  # a bool is not an integer
    flag = Param("refine", True, "Refine.")
    with pytest.raises(ParameterError, match=r"expects a bool \(true or false\), got 1"):
        flag.check(1)
    variant = Param("variant", "sdf", "Variant.", choices=("sdf", "nosdf"))
    assert variant.check("nosdf") == "nosdf"
    with pytest.raises(ParameterError, match="expects one of sdf, nosdf, got 'SDF'"):
        variant.check("SDF")
    tail = Param("ddim_tail", (50, 20, 5), "Tail.", low=0, high=999)
    assert tail.check((40, 4)) == [40, 4]
    for bad in ([], [50, -1], [50, 2.5], "50"):
        with pytest.raises(ParameterError, match="expects an array of integers each in"):
            tail.check(bad)


def test_every_default_is_valid_and_every_double_has_a_range() -> None:
    for node in NODE_MODULES:
        for p in node_params(node):
            assert p.check(p.default) is not None or p.kind == "string"
            if p.kind in ("double", "integer"):
                assert p.low is not None and p.high is not None, (node, p.name)
            assert p.description.endswith((".", ")")), (node, p.name)


def test_descriptors_carry_ranges_and_read_only() -> None:
    params = {p.name: p for p in node_params("cdm")}
    period = params["period_s"].descriptor()
    assert period.read_only and period.floating_point_range[0].from_value == 0.001
    assert period.floating_point_range[0].to_value == 1.0 and "(s)" in period.description
    seed = params["seed"].descriptor()
    assert seed.integer_range[0].from_value == 0 and seed.integer_range[0].step == 1
    assert params["variant"].descriptor().additional_constraints == "one of: sdf, nosdf"


def test_dob_gains_are_the_observers_defaults() -> None:
    from cdm_ros.estimation import dob
    from cdm_ros.nodes import dob_node

    assert dob_node.DEFAULT_GAIN_JOINT == dob.DEFAULT_GAIN_JOINT
    assert dob_node.DEFAULT_GAIN_BASE == dob.DEFAULT_GAIN_BASE


# --------------------------------------------------- the parameter file and the docs
def _config() -> dict:
    return YAML(typ="safe").load((ROOT / "config" / "cdm_ros.yaml").read_text())


def test_parameter_file_has_every_parameter_with_its_default() -> None:
    config = _config()
    text = (ROOT / "config" / "cdm_ros.yaml").read_text()
    # no `/**` section: a `-p` after the file would lose to the node sections (below)
    assert set(config) == set(NODE_MODULES)
    for node in NODE_MODULES:
        given = config[node]["ros__parameters"]
        for p in node_params(node):
            if p.default_note:  # derived or per run: documented, commented out
                assert re.search(rf"^ +# {p.name}: ", text, re.M), (node, p.name)
                assert p.name not in given
                continue
            assert p.name in given, f"{node}: {p.name} missing from config/cdm_ros.yaml"
            value = given[p.name]
            assert p.check(value) == p.check(p.default), (node, p.name, value)
        assert set(given) <= {p.name for p in node_params(node)}, node


def test_every_parameter_line_has_a_comment() -> None:
    lines = (ROOT / "config" / "cdm_ros.yaml").read_text().splitlines()
    for i, line in enumerate(lines):
        if re.match(r"^ {4}\w+:", line):
            assert lines[i - 1].lstrip().startswith("#"), f"undocumented: {line.strip()}"


def test_msg_conventions_documents_every_parameter() -> None:
    text = (ROOT / "msg_conventions.md").read_text()
    section = text[text.index("## Parameters"):]
    for node in NODE_MODULES:
        part = section[section.index(f"### `{node}`"):]
        part = part[: part.find("\n### ", 1) if "\n### " in part[1:] else len(part)]
        for p in node_params(node):
            if p.name in {c.name for c in COMMON}:
                assert f"`{p.name}`" in section, p.name  # the common table
            else:
                assert f"`{p.name}`" in part, f"{node}: {p.name} not in msg_conventions.md"


def test_setup_installs_the_parameter_file() -> None:
    setup = (ROOT / "setup.py").read_text()
    assert "rel_glob('config/*.yaml')" in setup and "'/config'" in setup


# ------------------------------------------------------------------ node processes
def _run(module: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True,
                          text=True, timeout=timeout)


def test_bad_values_are_one_line_and_exit_1() -> None:
    cases = [
        ("cdm_ros.nodes.cdm_node", "seed:=abc",
         "cdm: error: parameter 'seed' expects an integer in [0, 2147483647], got 'abc'"),
        ("cdm_ros.nodes.cdm_node", "period_s:=5.0",
         "cdm: error: parameter 'period_s' expects a double in [0.001, 1] s, got 5.0"),
        ("cdm_ros.nodes.dob_node", "input_reliability:=maybe",
         "dob: error: parameter 'input_reliability' expects one of reliable, best_effort"),
        ("cdm_ros.nodes.qp_checker_node", "top_m:=0",
         "qp_checker: error: parameter 'top_m' expects an integer in [1, 1024], got 0"),
    ]
    procs = [subprocess.Popen([sys.executable, "-m", module, "--ros-args", "-p", arg],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for module, arg, _ in cases]  # in parallel: each imports its node
    for proc, (module, arg, expected) in zip(procs, cases, strict=True):
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 1, (module, arg, out, err)
        assert err.strip().startswith(expected), (module, arg, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in out + err


def test_a_value_given_after_the_parameter_file_wins() -> None:
    """`--params-file config/cdm_ros.yaml -p gain_joint:=3000.0`: the -p value reaches
    the node (3000 x 1 ms breaks the observer's limit, so the node says so and exits)."""
    result = _run("cdm_ros.nodes.dob_node", "--ros-args", "--params-file",
                  str(ROOT / "config" / "cdm_ros.yaml"), "-p", "gain_joint:=3000.0")
    assert result.returncode == 1
    assert result.stderr.strip() == ("dob: error: need gain_joint * sample_period_s < 1 "
                                     "and gain_base * sample_period_s < 1, got 3, 0.1")


def test_help_lists_parameters_and_exits_0() -> None:
    plain = _run("cdm_ros.nodes.dob_node", "--help")
    ros = _run("cdm_ros.nodes.dob_node", "--ros-args", "--help")
    for result in (plain, ros):
        assert result.returncode == 0 and "Traceback" not in result.stdout + result.stderr
        assert "gain_joint (a double in [0.001, 10000] 1/s; default 100)" in result.stdout
        assert "Momentum observer gain K_J." in result.stdout
        assert "input_reliability (one of reliable, best_effort" in result.stdout
    unknown = _run("cdm_ros.nodes.dob_node", "--bogus")
    assert unknown.returncode == 2 and "unknown argument '--bogus'" in unknown.stderr
    bad_ros = _run("cdm_ros.nodes.dob_node", "--ros-args", "--bogus")
    assert bad_ros.returncode == 1 and "Traceback" not in bad_ros.stderr
    assert bad_ros.stderr.strip() == "dob: error: unknown ROS arguments: ['--bogus']"


def _rclpy_loaded(pid: int) -> bool:
    try:
        return "_rclpy_pybind11" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def test_sigint_during_startup_exits_cleanly(tmp_path) -> None:
    """SIGINT as soon as the process has loaded rclpy's library (so: while importing, in
    rclpy.init or while constructing the node, whichever it is in by then): status 0, no
    traceback. The moment is found from /proc, not from a delay."""
    proc = subprocess.Popen([sys.executable, "-m", "cdm_ros.nodes.dob_node", "--ros-args",
                             "-p", f"count_file:={tmp_path / 'dob.json'}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        while not _rclpy_loaded(proc.pid) and proc.poll() is None:
            assert time.monotonic() < deadline, "rclpy never loaded"
            time.sleep(0.002)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert "Traceback" not in out and "KeyboardInterrupt" not in out, out


def test_started_as_node() -> None:
    from cdm_ros.nodes import started_as_node

    assert started_as_node("/ws/install/cdm_ros/bin/cdm_node", [])
    assert started_as_node("-m", ["python3", "-m", "cdm_ros.nodes.dob_node", "--ros-args"])
    assert started_as_node("-m", ["python3", "-m", "cdm_ros.nodes.recorder_node"])
    assert not started_as_node("/usr/bin/pytest", ["python3", "-m", "pytest", "test"])
    assert not started_as_node("cdm", ["python3", "/usr/bin/cdm", "demo"])


def test_parameter_services(tmp_path) -> None:
    """Real nodes: dob_node given an integer for a double (gain_joint:=50), cdm_node
    given a noisier F/T sensor and two refinement levers off; list, get, describe
    (ranges), set refused (read-only); the levers reach the refinement."""
    from rcl_interfaces.msg import ParameterType
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    from cdm_ros.nodes.testing import Probe, find_models, start_node, stop_node
    from cdm_ros.runtime.contact_detection import DEFAULT_DETECTOR

    model_dir, why = find_models()
    procs = {"dob": start_node("cdm_ros.nodes.dob_node", tmp_path / "dob.log",
                               {"gain_joint": 50})}
    if model_dir is not None:
        procs["cdm"] = start_node("cdm_ros.nodes.cdm_node", tmp_path / "cdm.log",
                                  {"model_dir": model_dir, "base_force_noise_n": 0.5,
                                   "pair_search": 0, "count_check": False})
    probe = Probe("param_client_probe")

    def call(future):
        assert probe.spin_until(future.done, 30.0), "no answer from the parameter service"
        return future.result()

    try:
        for node in procs:
            client = AsyncParameterClient(probe.node, node)
            assert probe.spin_until(client.services_are_ready, 60.0), \
                f"{node}: no parameter services\n" + (tmp_path / f"{node}.log").read_text()

            names = set(call(client.list_parameters()).result.names)
            assert {p.name for p in node_params(node)} <= names, node
            if node == "dob":
                values = call(client.get_parameters(["gain_joint", "gain_base"])).values
                assert values[0].type == ParameterType.PARAMETER_DOUBLE
                assert (values[0].double_value, values[1].double_value) == (50.0, 100.0)
                desc = call(client.describe_parameters(["gain_joint"])).descriptors[0]
                assert desc.read_only and desc.floating_point_range[0].to_value == 10000.0
                assert "Momentum observer gain" in desc.description
                result = call(client.set_parameters(
                    [Parameter("gain_base", value=10.0)])).results[0]
                assert not result.successful and "read-only" in result.reason
                after = call(client.get_parameters(["gain_base"])).values[0].double_value
                assert after == 100.0
            else:  # the F/T noise reached the contact detector's default threshold
                got = call(client.get_parameters(["contact_force_threshold_n",
                                                  "contact_torque_threshold_nm"])).values
                assert got[0].double_value == pytest.approx(
                    2 * DEFAULT_DETECTOR.force_threshold_n)
                assert got[1].double_value == pytest.approx(DEFAULT_DETECTOR.torque_threshold_nm)
                desc = call(client.describe_parameters(["n_samples"])).descriptors[0]
                assert desc.integer_range[0].from_value == 2
    finally:
        probe.close()
        codes = {node: stop_node(proc) for node, proc in procs.items()}
    assert codes == {node: 0 for node in procs}, codes
    if model_dir is None:
        pytest.skip(f"cdm_node part: {why}")
    # the refinement was built with the levers given as parameters
    log = (tmp_path / "cdm.log").read_text()
    assert "refinement: force prior 10 N/s, pair search 0, count check off" in log, log


def test_declaration_by_rclpy_is_one_line_too() -> None:
    """The path for an rclpy without Node._parameter_overrides (rclpy applies the
    override): its refusals are one ParameterError line too, values come through."""
    import rclpy
    from rclpy.context import Context

    from cdm_ros.nodes.common import BaseNode

    class Tiny(BaseNode):
        publishes_diagnostics = False
        PARAMS = (Param("gain", 1.0, "Gain.", "1/s", 0.0, 10.0),
                  Param("level", 1.0, "Level.", "", 0.0, 10.0),
                  Param("big", 1.0, "Big.", "", 0.0, 10.0))

    context = Context()
    rclpy.init(args=["tiny", "--ros-args", "-p", "gain:=abc", "-p", "level:=3.0",
                     "-p", "big:=30.0"], context=context)
    try:
        node = Tiny("tiny", context=context)
        specs = {p.name: p for p in Tiny.PARAMS}
        assert node._declare_by_rclpy(specs["level"]) == 3.0
        with pytest.raises(ParameterError, match=r"^parameter 'gain' expects a double in "
                                                 r"\[0, 10\] 1/s \(.*\)$"):
            node._declare_by_rclpy(specs["gain"])
        with pytest.raises(ParameterError, match=r"^parameter 'big' expects a double"):
            node._declare_by_rclpy(specs["big"])
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
