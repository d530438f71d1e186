"""The nodes' parameters as data: name, type, default, unit, range, description.

Each node lists its parameters in a table of `Param` (its class attribute `PARAMS`, plus
`COMMON` for every node); from that one table come the ROS declaration (a
ParameterDescriptor with the range, read-only where the node reads the value only at
startup), the check of a value given on the command line or in a parameter file (one
line naming the parameter and what it expects: `ParameterError`), `--help`, and the
tests that hold config/cdm_ros.yaml and msg_conventions.md to it. Nothing here needs
ROS except `Param.descriptor`.

Types follow the default: bool, int (integer), float (double), str (string), a tuple of
int, float or str (integer / double / string array). A double parameter also takes an integer
(`-p period_s:=1` is 1.0): ROS types `1` as an integer, and refusing it would only
annoy. Ranges are inclusive, as ROS's FloatingPointRange / IntegerRange.
"""

from __future__ import annotations

import array
import math
import textwrap
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

INT32_MAX = 2**31 - 1


class ParameterError(ValueError):
    """A parameter value the node cannot use: the message is one line for the user."""


@dataclass(frozen=True)
class Param:
    """One parameter of a node (see the module docstring)."""

    name: str
    default: Any
    description: str
    unit: str = ""
    low: float | None = None
    """Inclusive lower bound (numbers; for an integer array, of each element)."""
    high: float | None = None
    """Inclusive upper bound."""
    choices: tuple[str, ...] = ()
    """The accepted values of a string parameter (empty: any)."""
    read_only: bool = True
    """The node reads the value once at startup (all of them today)."""
    default_note: str = ""
    """Why the default is not simply the value used: derived by the node from other
    parameters, or required per run (shown by --help; such parameters are commented out
    in config/cdm_ros.yaml, so that the file does not fix them)."""

    # -- type
    @property
    def kind(self) -> str:
        """ROS type name: bool, integer, double, string, integer_array, double_array,
        string_array."""
        d = self.default
        if isinstance(d, bool):
            return "bool"
        if isinstance(d, int):
            return "integer"
        if isinstance(d, float):
            return "double"
        if isinstance(d, str):
            return "string"
        if isinstance(d, tuple) and d and all(isinstance(v, str) for v in d):
            return "string_array"
        if isinstance(d, tuple) and d and all(isinstance(v, int) and not isinstance(v, bool)
                                              for v in d):
            return "integer_array"
        if isinstance(d, tuple) and d and all(isinstance(v, float) for v in d):
            return "double_array"
        raise TypeError(f"parameter {self.name}: unsupported default {d!r}")

    def expects(self) -> str:
        """What a value must be, in words: 'a double in [0.001, 1] s'."""
        article = {"integer": "an integer", "integer_array": "an array of integers",
                   "double_array": "an array of doubles",
                   "string_array": "an array of strings", "bool": "a bool (true or false)",
                   "double": "a double", "string": "a string"}[self.kind]
        text = article
        if self.choices:
            text = "one of " + ", ".join(self.choices)
        if self.low is not None or self.high is not None:
            low = "-inf" if self.low is None else _fmt(self.low)
            high = "inf" if self.high is None else _fmt(self.high)
            each = " each" if self.kind in ("integer_array", "double_array") else ""
            text += f"{each} in [{low}, {high}]"
        if self.unit:
            text += f" {self.unit}"
        return text

    # -- checking
    def check(self, value: Any) -> Any:
        """The value as the node uses it (an integer given for a double becomes a float;
        arrays become lists); ParameterError naming the parameter otherwise."""
        kind = self.kind
        if kind == "double" and _is_int(value):
            value = float(value)
        ok = {"bool": lambda v: isinstance(v, bool), "integer": _is_int,
              "double": lambda v: isinstance(v, float), "string": lambda v: isinstance(v, str),
              "integer_array": lambda v: _is_array(v, _is_int),
              "double_array": lambda v: _is_array(v, lambda e: _is_int(e)
                                                  or isinstance(e, float)),
              "string_array": lambda v: _is_array(v, lambda e: isinstance(e, str))}[kind]
        if not ok(value):
            raise self._error(value)
        if kind.endswith("_array"):
            value = [float(v) for v in value] if kind == "double_array" else list(value)
        numbers = value if kind in ("integer_array", "double_array") else [value] if kind in (
            "integer", "double") else []
        if any(not self._in_range(v) for v in numbers):
            raise self._error(value)
        if self.choices and value not in self.choices:
            raise self._error(value)
        return value

    def _in_range(self, v: float) -> bool:
        if isinstance(v, float) and math.isnan(v):
            return False
        return ((self.low is None or v >= self.low)
                and (self.high is None or v <= self.high))

    def _error(self, value: Any) -> ParameterError:
        return ParameterError(f"parameter '{self.name}' expects {self.expects()}, "
                              f"got {_describe(value)}")

    # -- ROS
    def descriptor(self):
        """rcl_interfaces/ParameterDescriptor: description (with unit), range, read_only."""
        from rcl_interfaces.msg import (
            FloatingPointRange,
            IntegerRange,
            ParameterDescriptor,
        )

        desc = ParameterDescriptor(description=self.help_text(), read_only=self.read_only)
        if self.choices:
            desc.additional_constraints = "one of: " + ", ".join(self.choices)
        elif self.kind in ("integer_array", "double_array") and (
                self.low is not None or self.high is not None):
            desc.additional_constraints = "each element " + self.expects().split(" each ")[1]
        if self.kind == "double" and (self.low is not None or self.high is not None):
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(-math.inf if self.low is None else self.low),
                to_value=float(math.inf if self.high is None else self.high), step=0.0)]
        if self.kind == "integer" and (self.low is not None or self.high is not None):
            desc.integer_range = [IntegerRange(
                from_value=int(-INT32_MAX if self.low is None else self.low),
                to_value=int(INT32_MAX if self.high is None else self.high), step=1)]
        return desc

    def help_text(self) -> str:
        unit = f" ({self.unit})" if self.unit and f"({self.unit})" not in self.description \
            else ""
        return self.description + unit


def _fmt(v: float) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_array(v: Any, element_ok) -> bool:
    """A non-empty list / tuple / array.array (rclpy gives either) of valid elements."""
    if not isinstance(v, list | tuple | array.array):
        return False
    return len(v) > 0 and all(element_ok(e) for e in v)


def _describe(value: Any) -> str:
    kind = ("a bool" if isinstance(value, bool) else "an integer" if _is_int(value)
            else "a double" if isinstance(value, float) else "a string"
            if isinstance(value, str) else "an array" if isinstance(value, list | tuple)
            else type(value).__name__)
    if isinstance(value, list | tuple) and not value:
        return "an empty array"
    return f"{value!r} ({kind})"


def format_default(p: Param) -> str:
    d = p.default
    if p.kind.endswith("_array"):
        text = "[" + ", ".join(str(v) for v in d) + "]"
    elif isinstance(d, bool):
        text = "true" if d else "false"
    elif isinstance(d, str):
        text = repr(d)
    else:
        text = _fmt(d)
    return text + (f", {p.default_note}" if p.default_note else "")


def help_lines(params: Iterable[Param]) -> list[str]:
    """One entry per parameter for --help: name, type and range, default, description."""
    lines = []
    for p in params:
        lines.append(f"  {p.name} ({p.expects()}; default {format_default(p)})")
        lines += textwrap.wrap(p.description, 88, initial_indent=" " * 6,
                               subsequent_indent=" " * 6)
    return lines


def check_unique(params: Iterable[Param]) -> tuple[Param, ...]:
    """The table as a tuple; a name twice is a programming error."""
    params = tuple(params)
    names = [p.name for p in params]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ValueError(f"parameters declared twice: {sorted(dup)}")
    return params
