"""The package's dependencies run one way, base to top, with no cycle between modules.

Every import counts, at module level or inside a function (even under TYPE_CHECKING):
a lazy import is still a dependency. A package (or top-level module) may import its
own modules and those of lower layers only.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "cdm_ros"

LAYERS: tuple[tuple[str, ...], ...] = (
    ("__init__", "constants", "files", "ros_env", "speed"),
    ("robot", "sensor_noise", "clustering"),
    ("observation",),
    ("sim", "estimation"),
    ("dataset", "qp"),
    ("diffusion",),
    ("model",),
    ("inference",),
    ("runtime",),
    ("bag",),
    ("nodes",),
    ("eval",),
    ("demo",),
    ("bench",),
    ("cli",),
)
"""Lowest first. `cdm_ros/__init__.py`'s docstring says what each layer is for."""

RANK = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__" and len(parts) > 2:
        parts.pop()
    return ".".join(parts)


def imported_modules(source: str, module: str, is_package: bool = False) -> set[str]:
    """Every cdm_ros module that `source` (the text of `module`) imports; a
    `from pkg import name` counts as pkg.name where that is a module, else as pkg."""
    package = module if is_package else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(source, module)):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:
                candidate = f"{base}.{alias.name}"
                found.add(candidate if _is_module(candidate) else base)
    return {m for m in found if m == "cdm_ros" or m.startswith("cdm_ros.")}


def _is_module(name: str) -> bool:
    rel = Path(*name.split(".")[1:])
    return (ROOT / rel).with_suffix(".py").exists() or (ROOT / rel / "__init__.py").exists()


def unit_of(module: str) -> str:
    """The layered unit of a module: its package below cdm_ros, or the top-level module."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


MODULES = {module_name(p): p for p in sorted(ROOT.rglob("*.py"))}
GRAPH = {m: imported_modules(p.read_text(), m, p.name == "__init__.py") - {m}
         for m, p in MODULES.items()}


def upward_imports(module: str, imports: set[str]) -> list[str]:
    """The imports of `module` that go to its own layer's other units or above."""
    unit = unit_of(module)
    return sorted(m for m in imports if unit_of(m) != unit and RANK[unit_of(m)] >= RANK[unit])


def test_every_package_and_top_level_module_has_a_layer() -> None:
    units = {unit_of(m) for m in MODULES}
    assert units - set(RANK) == set(), "add the new package to LAYERS"
    assert set(RANK) - units == set(), "LAYERS names a package that does not exist"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_only_its_own_package_and_lower_layers(module: str) -> None:
    upward = upward_imports(module, GRAPH[module])
    assert upward == [], f"{module} (layer {RANK[unit_of(module)]}) imports {upward}"


def test_no_import_cycle_between_modules() -> None:
    # Tarjan's strongly connected components; any component of two or more is a cycle.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in GRAPH.get(v, ()):
            if w not in MODULES:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for m in sorted(MODULES):
        if m not in index:
            visit(m)
    assert cycles == []


def test_a_lazy_upward_or_sideways_import_is_caught() -> None:
    # The rule can fail: an import inside a function, relative or absolute, counts.
    lazy = "def f():\n    from cdm_ros.nodes.common import qos\n"
    assert upward_imports("cdm_ros.robot.probe", imported_modules(
        lazy, "cdm_ros.robot.probe")) == ["cdm_ros.nodes.common"]
    sideways = "from ..estimation import dob\n"
    assert upward_imports("cdm_ros.sim.probe", imported_modules(
        sideways, "cdm_ros.sim.probe")) == ["cdm_ros.estimation.dob"]
    down = "import cdm_ros.robot.kinematics\nfrom . import stream\n"
    assert upward_imports("cdm_ros.sim.probe", imported_modules(down, "cdm_ros.sim.probe")) == []
