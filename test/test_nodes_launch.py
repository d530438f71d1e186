"""launch/cdm.launch.py starts the four nodes with parameters they really declare.

There is no ROS launch install here, so `launch` and `launch_ros` are stand-ins that
record what the launch description asks for.
"""

from __future__ import annotations

import importlib.util
import re
import sys
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class Recorded:
    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs


def _stub_modules(monkeypatch) -> None:
    names = {
        "launch": ["LaunchDescription"],
        "launch.actions": ["DeclareLaunchArgument", "ExecuteProcess"],
        "launch.conditions": ["IfCondition"],
        "launch.substitutions": ["FindExecutable", "LaunchConfiguration", "PythonExpression"],
        "launch_ros.actions": ["Node"],
        "launch_ros.parameter_descriptions": ["ParameterValue"],
    }
    for module, classes in names.items():
        mod = types.ModuleType(module)
        for cls in classes:
            setattr(mod, cls, type(cls, (Recorded,), {}))
        monkeypatch.setitem(sys.modules, module, mod)
    monkeypatch.setitem(sys.modules, "launch_ros", types.ModuleType("launch_ros"))


def _declared(module: str) -> set[str]:
    """Parameter names a node declares (`self.param("name", ...)` in its source)."""
    paths = [ROOT / "cdm_ros" / "nodes" / f"{module}.py", ROOT / "cdm_ros" / "nodes" / "common.py"]
    return {m for p in paths for m in re.findall(r'self\.param\(\s*"(\w+)"', p.read_text())}


def test_launch_description(monkeypatch) -> None:
    _stub_modules(monkeypatch)
    spec = importlib.util.spec_from_file_location("cdm_launch", ROOT / "launch" / "cdm.launch.py")
    launch_file = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch_file)
    entities = launch_file.generate_launch_description().args[0]
    nodes = {e.kwargs["executable"]: e.kwargs for e in entities
             if type(e).__name__ == "Node"}
    assert set(nodes) == {"sim_driver_node", "dob_node", "cdm_node", "qp_checker_node"}
    declared_args = {e.args[0] for e in entities if type(e).__name__ == "DeclareLaunchArgument"}
    for executable, kwargs in nodes.items():
        assert kwargs["package"] == "cdm_ros"
        params = {k for d in kwargs.get("parameters", []) for k in d}
        unknown = params - _declared(executable)
        assert not unknown, f"{executable}: launch sets undeclared parameters {unknown}"
    assert {"seed", "refine", "use_sim", "real_time_factor", "model_dir"} <= declared_args
    names = {kw["executable"]: kw["name"] for kw in nodes.values()}
    assert names["cdm_node"] == "cdm" and names["dob_node"] == "dob"
