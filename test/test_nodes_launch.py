"""launch/cdm.launch.py starts the four nodes with the parameter file and parameters they
really declare.

There is no ROS launch install here, so `launch` and `launch_ros` are stand-ins that
record what the launch description asks for; LaunchConfiguration's stand-in reads the
launch arguments from a dict (the launch context).
"""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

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
        "launch.actions": ["DeclareLaunchArgument", "ExecuteProcess", "OpaqueFunction"],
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
    return {a.kwargs["executable"]: a.kwargs for a in actions if type(a).__name__ == "Node"}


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
