"""package.xml resolves on Jazzy: every key is a Jazzy rosdep key, every import is declared.

The key list is ../shared/ros/rosdep_keys_jazzy.txt (ros/rosdistro's rosdep base.yaml and
python.yaml plus jazzy/distribution.yaml, at the commit its README names); the key checks
skip where that file is absent. The import checks need no list: every third-party
top-level import under cdm_ros/, launch/ and test/ must map, through the table below, to
a key package.xml declares (or be named in package.xml as having no key).
"""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
KEYS_FILE = ROOT.parent / "shared" / "ros" / "rosdep_keys_jazzy.txt"
DEPEND_TAGS = ("depend", "exec_depend", "build_depend", "build_export_depend",
               "buildtool_depend", "test_depend")

MODULE_KEYS = {
    # ROS packages: the module is the package
    **{m: m for m in ("rclpy", "ament_index_python", "builtin_interfaces", "rcl_interfaces",
                      "sensor_msgs", "geometry_msgs", "visualization_msgs", "std_msgs",
                      "diagnostic_msgs", "launch", "launch_ros")},
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "matplotlib": "python3-matplotlib",
    "mpl_toolkits": "python3-matplotlib",  # part of matplotlib
    "tqdm": "python3-tqdm",
    "ruamel": "python3-ruamel.yaml",
    "pinocchio": "pinocchio",  # PyPI's `pin`, a ROS package in Jazzy
    "proxsuite": "proxsuite",
    "onnxruntime": "python3-onnxruntime-pip",
    "mujoco": "python3-mujoco-pip",
    "rosbags": "python3-rosbags-pip",
    "pytest": "python3-pytest",
    "torch": "python3-torch",
    "trimesh": "python3-trimesh-pip",
    "skimage": "python3-skimage",
}
"""Top-level module -> the rosdep key that provides it."""
NOT_RUNTIME = {"torch", "skimage"}
"""Imported under cdm_ros/ by training or generation code only: a test_depend suffices."""
NO_KEY = {"onnx", "pymeshlab", "coacd", "ray"}
"""No Jazzy rosdep key exists (pip extras); package.xml must say so in a comment."""


def package() -> ET.Element:
    return ET.parse(ROOT / "package.xml").getroot()


def declared(tags: tuple[str, ...] = DEPEND_TAGS) -> dict[str, str]:
    """key -> tag of every dependency of package.xml."""
    return {e.text.strip(): e.tag for tag in tags for e in package().iter(tag)}


def third_party_imports(folder: Path) -> dict[str, set[str]]:
    """Top-level module -> files importing it (not stdlib, not cdm_ros, not local)."""
    local = {p.stem for p in folder.glob("*.py")} | {"cdm_ros"}
    found: dict[str, set[str]] = {}
    for path in sorted(folder.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top not in local:
                    found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


def test_every_dependency_is_a_jazzy_rosdep_key() -> None:
    if not KEYS_FILE.is_file():
        pytest.skip(f"{KEYS_FILE} not found (the rosdep key list lives in shared/)")
    keys = set(KEYS_FILE.read_text().split())
    unknown = sorted(k for k in declared() if k not in keys)
    assert not unknown, f"not rosdep keys of Jazzy: {unknown}"


def test_the_mapping_table_names_jazzy_keys() -> None:
    if not KEYS_FILE.is_file():
        pytest.skip(f"{KEYS_FILE} not found (the rosdep key list lives in shared/)")
    keys = set(KEYS_FILE.read_text().split())
    assert not sorted(set(MODULE_KEYS.values()) - keys)


def test_every_runtime_import_is_an_exec_depend() -> None:
    runtime = declared(("depend", "exec_depend"))
    anything = declared()
    missing = {}
    for folder in ("cdm_ros", "launch"):
        for module, files in third_party_imports(ROOT / folder).items():
            if module in NO_KEY:
                continue
            key = MODULE_KEYS.get(module)
            wanted = anything if module in NOT_RUNTIME else runtime
            if key is None or key not in wanted:
                missing[module] = sorted(files)[:3]
    assert not missing, f"imports without a declared rosdep key: {missing}"


def test_every_test_import_is_declared() -> None:
    anything = declared()
    missing = {m: sorted(f)[:3] for m, f in third_party_imports(ROOT / "test").items()
               if m not in NO_KEY and MODULE_KEYS.get(m) not in anything}
    assert not missing, f"test imports without a declared rosdep key: {missing}"


def test_modules_without_a_key_are_named_in_package_xml() -> None:
    text = (ROOT / "package.xml").read_text()
    comment = text[text.index("No Jazzy rosdep key exists"):]
    assert all(m in comment for m in NO_KEY)


def test_licence_notice_and_maintainer() -> None:
    root = package()
    licences = {e.text: e.get("file") for e in root.iter("license")}
    assert licences["Apache-2.0"] == "LICENSE"
    assert (ROOT / "LICENSE").read_text().split()[:4] == ["Apache", "License", "Version",
                                                           "2.0,"]
    kinova = "cdm_ros/robot/description/meshes/kinova/LICENSE"
    assert licences["BSD-3-Clause"] == kinova and (ROOT / kinova).is_file()
    assert kinova in (ROOT / "NOTICE").read_text()
    maintainer = root.find("maintainer")
    assert maintainer.get("email") == "cdm-ros@users.noreply.github.com"
    assert ".invalid" not in (ROOT / "setup.py").read_text()


def test_setup_requires_ruamel_yaml() -> None:
    tree = ast.parse((ROOT / "setup.py").read_text())
    call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call)
                and getattr(n.func, "id", "") == "setup")
    requires = next(k.value for k in call.keywords if k.arg == "install_requires")
    assert "ruamel.yaml" in ast.literal_eval(requires)
    pins = (ROOT / "constraints.txt").read_text().split()
    assert any(p.startswith("ruamel.yaml==") for p in pins)
