"""launch/cdm.launch.py starts the four nodes with the parameter file and parameters they
really declare.

There is no ROS launch install here, so `launch` and `launch_ros` are stand-ins that
record what the launch description asks for; LaunchConfiguration's stand-in reads the
launch arguments from a dict (the launch context).
"""

from __future__ import annotations

import importlib.util
import re
import sys
import types
from pathlib import Path
from urllib.parse import unquote, urlparse

ROOT = Path(__file__).resolve().parents[1]


class Recorded:
    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs


class LaunchConfiguration(Recorded):
    def perform(self, context: dict) -> str:
        return context.get(self.args[0], "")


def _stub_modules(monkeypatch) -> None:
    names = {
        "launch": ["LaunchDescription"],
        "launch.actions": ["DeclareLaunchArgument", "ExecuteProcess", "LogInfo",
                           "OpaqueFunction"],
        "launch.conditions": ["IfCondition"],
        "launch.substitutions": ["FindExecutable", "PathJoinSubstitution",
                                 "PythonExpression"],
        "launch_ros.actions": ["Node"],
        "launch_ros.parameter_descriptions": ["ParameterValue"],
        "launch_ros.substitutions": ["FindPackageShare"],
    }
    for module, classes in names.items():
        mod = types.ModuleType(module)
        for cls in classes:
            setattr(mod, cls, type(cls, (Recorded,), {}))
        monkeypatch.setitem(sys.modules, module, mod)
    sys.modules["launch.substitutions"].LaunchConfiguration = LaunchConfiguration
    monkeypatch.setitem(sys.modules, "launch_ros", types.ModuleType("launch_ros"))


def _declared(executable: str) -> set[str]:
    """Parameter names a node declares (its table and the common one)."""
    from cdm_ros.nodes.common import all_params

    module = importlib.import_module(f"cdm_ros.nodes.{executable}")
    node_class = next(v for v in vars(module).values()
                      if isinstance(v, type) and getattr(v, "PARAMS", None) is module.PARAMS)
    return {p.name for p in all_params(node_class)}


def _launch(monkeypatch):
    _stub_modules(monkeypatch)
    spec = importlib.util.spec_from_file_location("cdm_launch", ROOT / "launch" / "cdm.launch.py")
    launch_file = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch_file)
    return launch_file


def _nodes(entities, context: dict) -> dict[str, dict]:
    opaque = next(e for e in entities if type(e).__name__ == "OpaqueFunction")
    actions = opaque.kwargs["function"](context)
    return {a.kwargs["executable"]: a.kwargs for a in actions if type(a).__name__ == "Node"
            and a.kwargs["package"] == "cdm_ros"}


def test_launch_description(monkeypatch) -> None:
    launch_file = _launch(monkeypatch)
    entities = launch_file.generate_launch_description().args[0]
    declared_args = {e.args[0]: e.kwargs["default_value"] for e in entities
                     if type(e).__name__ == "DeclareLaunchArgument"}
    assert {"seed", "refine", "use_sim", "real_time_factor", "model_dir",
            "params_file"} <= set(declared_args)
    # the installed parameter file by default
    default_file = declared_args["params_file"]
    parts = default_file.args[0]
    assert type(parts[0]).__name__ == "FindPackageShare" and parts[1:] == ["config",
                                                                           "cdm_ros.yaml"]
    assert (ROOT / "config" / "cdm_ros.yaml").is_file()
    nodes = _nodes(entities, {})
    assert set(nodes) == {"sim_driver_node", "dob_node", "cdm_node", "qp_checker_node"}
    for executable, kwargs in nodes.items():
        assert kwargs["package"] == "cdm_ros"
        params_file, given = kwargs["parameters"]
        assert type(params_file).__name__ == "LaunchConfiguration"
        assert params_file.args[0] == "params_file"
        assert given == {}, f"{executable}: an empty launch argument must not override"
    names = {kw["executable"]: kw["name"] for kw in nodes.values()}
    assert names["cdm_node"] == "cdm" and names["dob_node"] == "dob"


def test_launch_arguments_override_declared_parameters(monkeypatch) -> None:
    launch_file = _launch(monkeypatch)
    entities = launch_file.generate_launch_description().args[0]
    every = {name: "1" for name, *_ in launch_file.OVERRIDES}
    nodes = _nodes(entities, every)
    for executable, kwargs in nodes.items():
        given = kwargs["parameters"][1]
        unknown = set(given) - _declared(executable)
        assert not unknown, f"{executable}: launch sets undeclared parameters {unknown}"
    cdm = nodes["cdm_node"]["parameters"][1]
    assert {"seed", "refine", "period_s", "model_dir", "variant"} <= set(cdm)
    assert cdm["model_dir"].kwargs["value_type"] is str  # a folder named 123 stays a string
    assert cdm["seed"].kwargs["value_type"] is None  # YAML rules; the node checks the type
    assert set(nodes["sim_driver_node"]["parameters"][1]) >= {"seed", "scenarios"}
    only_seed = _nodes(entities, {"seed": "3"})
    assert set(only_seed["cdm_node"]["parameters"][1]) == {"seed"}
    assert only_seed["dob_node"]["parameters"][1] == {}


def _actions(launch_file, context: dict) -> list:
    entities = launch_file.generate_launch_description().args[0]
    opaque = next(e for e in entities if type(e).__name__ == "OpaqueFunction")
    return opaque.kwargs["function"](context)


def test_input_topics_are_remapped_in_every_node(monkeypatch) -> None:
    launch_file = _launch(monkeypatch)
    entities = launch_file.generate_launch_description().args[0]
    declared = {e.args[0]: e.kwargs["default_value"] for e in entities
                if type(e).__name__ == "DeclareLaunchArgument"}
    assert declared["joint_states_topic"] == "/joint_states"
    assert declared["base_ft_topic"] == "/base_ft"
    for executable, kwargs in _nodes(entities, {}).items():
        remaps = {src: dst.args[0] for src, dst in kwargs["remappings"]}
        assert remaps == {"/joint_states": "joint_states_topic",
                          "/base_ft": "base_ft_topic"}, executable
    recorder = next(e for e in entities if type(e).__name__ == "ExecuteProcess")
    cmd = recorder.kwargs["cmd"]
    remapped = [cmd[i + 1] for i, a in enumerate(cmd) if a == "-r"]
    assert [r[0] for r in remapped] == ["/joint_states:=", "/base_ft:="]
    assert [r[1].args[0] for r in remapped] == ["joint_states_topic", "base_ft_topic"]


def test_viewers_only_when_installed(monkeypatch) -> None:
    launch_file = _launch(monkeypatch)
    context = {"robot_state_publisher": "true", "rviz": "true"}
    monkeypatch.setattr(launch_file, "installed", lambda package: False)
    logs = [a for a in _actions(launch_file, context) if type(a).__name__ == "LogInfo"]
    assert len(logs) == 2
    assert "robot_state_publisher is not installed" in logs[0].kwargs["msg"]
    assert "rviz2 is not installed" in logs[1].kwargs["msg"]
    monkeypatch.setattr(launch_file, "installed", lambda package: True)
    actions = _actions(launch_file, context)
    by_package = {a.kwargs["package"]: a.kwargs for a in actions
                  if type(a).__name__ == "Node"}
    rsp = by_package["robot_state_publisher"]
    value = rsp["parameters"][0]["robot_description"]
    assert value.kwargs["value_type"] is str  # not parsed as YAML by launch_ros
    description = value.args[0]
    assert "<robot" in description and 'filename="meshes/' not in description
    rviz = by_package["rviz2"]["arguments"]
    assert rviz[0] == "-d" and rviz[1].args[0][1:] == ["rviz", "cdm.rviz"]
    assert (ROOT / "rviz" / "cdm.rviz").is_file()
    without = _actions(launch_file, {"robot_state_publisher": "false", "rviz": "false"})
    assert {a.kwargs["package"] for a in without if type(a).__name__ == "Node"} == {
        "cdm_ros"}


def test_rviz_robot_description_has_absolute_mesh_uris(monkeypatch, tmp_path) -> None:
    launch_file = _launch(monkeypatch)
    urdf = launch_file.package_urdf()
    assert urdf.is_file()
    text = launch_file.rviz_robot_description(urdf)
    uris = re.findall(r'<mesh\b[^>]*filename="([^"]+)"', text)
    assert uris and all(u.startswith("file:///") for u in uris)
    for uri in uris:  # every mesh exists where the URI points
        assert Path(unquote(urlparse(uri).path)).is_file(), uri
    assert "kinova/base_link.STL" in text and ".obj" in text
    # the URDF itself keeps its relative paths (Pinocchio and MuJoCo read them)
    assert 'filename="meshes/kinova/base_link.STL"' in urdf.read_text()
    other = tmp_path / "r.urdf"
    other.write_text('<robot><mesh filename="package://p/a.stl"/>'
                     '<mesh scale="1 1 1" filename="m/b.stl"/></robot>')
    out = launch_file.rviz_robot_description(other)
    assert 'filename="package://p/a.stl"' in out
    assert f'filename="{(tmp_path / "m" / "b.stl").as_uri()}"' in out


def test_use_sim_time_reaches_every_node_and_the_recorder(monkeypatch) -> None:
    launch_file = _launch(monkeypatch)
    entities = launch_file.generate_launch_description().args[0]
    for kwargs in _nodes(entities, {"use_sim_time": "true"}).values():
        assert kwargs["parameters"][1]["use_sim_time"] is True
    for kwargs in _nodes(entities, {"use_sim_time": "false"}).values():
        assert "use_sim_time" not in kwargs["parameters"][1]
    monkeypatch.setattr(launch_file, "installed", lambda package: True)
    rsp = next(a for a in _actions(launch_file, {"use_sim_time": "true",
                                                 "robot_state_publisher": "true"})
               if type(a).__name__ == "Node" and a.kwargs["package"] != "cdm_ros")
    assert rsp.kwargs["parameters"][0]["use_sim_time"] is True
    recorder = next(e for e in entities if type(e).__name__ == "ExecuteProcess")
    cmd = recorder.kwargs["cmd"]
    values = [cmd[i + 1] for i, a in enumerate(cmd) if a == "-p"]
    assert any(v[0] == "use_sim_time:=" and v[1].args[0] == "use_sim_time" for v in values)


def test_composition_runs_the_composed_nodes_in_one_process(monkeypatch) -> None:
    """composition:=dob_cdm / dob_cdm_qp: composed_node instead of those nodes, without
    a node name (it would rename every node of the process), with the parameter file
    and the overrides of every node inside it, and --qp-checker when it runs that one."""
    import pytest

    launch_file = _launch(monkeypatch)
    entities = launch_file.generate_launch_description().args[0]
    declared = {e.args[0] for e in entities if type(e).__name__ == "DeclareLaunchArgument"}
    assert "composition" in declared
    every = {name: "1" for name, *_ in launch_file.OVERRIDES}
    inside_names = {"dob_cdm": ("dob_node", "cdm_node"),
                    "dob_cdm_qp": ("dob_node", "cdm_node", "qp_checker_node")}
    for composition, inside in inside_names.items():
        nodes = _nodes(entities, {**every, "composition": composition})
        separate = {"sim_driver_node", "dob_node", "cdm_node", "qp_checker_node"}
        assert set(nodes) == separate - set(inside) | {"composed_node"}, composition
        composed = nodes["composed_node"]
        assert "name" not in composed
        assert composed["arguments"] == (["--qp-checker"] if "qp_checker_node" in inside
                                         else [])
        params_file, given = composed["parameters"]
        assert params_file.args[0] == "params_file"
        union = set().union(*(_declared(e) for e in inside))
        assert given and set(given) <= union
        assert {"seed", "refine", "period_s", "pair_tolerance_s"} <= set(given)
    with pytest.raises(ValueError, match="composition"):
        _nodes(entities, {"composition": "all_in_one"})
