"""``cdm bench``: run the registered benchmark sections and merge their results.

Each section is a function ``run_bench(repeats) -> dict`` in its own module, named in
SECTIONS by a ``"module:function"`` string and imported only when it runs. Its dict
holds the section's own top-level keys (e.g. ``{"qp_us": {"p50": ..., "p99": ...}}``);
the dicts are merged into one, with ``meta`` (machine, load, versions, and per section
its wall time and the share of CPU time the hypervisor stole meanwhile) added, printed
as JSON and written to ``--json F``.

``--only a,b`` runs those sections (default: all); ``--repeats N`` is passed to each
section, which says what it repeats (default: each section's own default).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path
from typing import Any

from cdm_ros.bench.timing import cpu_steal_ticks, machine_info, reference_workload, steal_pct
from cdm_ros.files import write_json_atomic

SECTIONS: dict[str, str] = {
    "qp": "cdm_ros.bench.qp:run_bench",
    "dataset": "cdm_ros.bench.dataset:run_bench",
    "inference": "cdm_ros.bench.inference:run_bench",
    "pipeline": "cdm_ros.bench.pipeline:run_bench",
}
"""Section name -> "module:function". Add a section by adding one line here."""

def load_section(name: str):
    """The benchmark function of section `name` (imported now)."""
    module, _, func = SECTIONS[name].partition(":")
    return getattr(importlib.import_module(module), func)


def merge(into: dict[str, Any], part: dict[str, Any], section: str) -> None:
    """Add a section's keys; two sections writing the same key is a bug, not a merge."""
    for key, value in part.items():
        if key in into:
            raise ValueError(f"bench section {section!r} repeats the key {key!r}")
        into[key] = value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="F", type=Path, default=None,
                        help="also write the results to this JSON file")
    parser.add_argument("--only", metavar="A,B", default=None,
                        help=f"comma-separated sections to run (of: {', '.join(SECTIONS)})")
    parser.add_argument("--repeats", type=int, default=None,
                        help="passed to each section (default: the section's own)")


def run(args: argparse.Namespace) -> int:
    names = list(SECTIONS) if args.only is None else [
        s.strip() for s in args.only.split(",") if s.strip()]
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        print(f"cdm bench: unknown section(s) {', '.join(unknown)}; "
              f"known: {', '.join(SECTIONS)}", file=sys.stderr)
        return 2
    results: dict[str, Any] = {"meta": machine_info()}
    for name in names:
        func = load_section(name)
        print(f"cdm bench: running {name} ...", file=sys.stderr)
        meta = results["meta"]
        meta.setdefault("reference_ms", {})[name] = round(reference_workload(), 2)
        t0, ticks0 = time.perf_counter(), cpu_steal_ticks()
        part = func() if args.repeats is None else func(repeats=args.repeats)
        merge(results, part, name)
        meta.setdefault("section_seconds", {})[name] = round(time.perf_counter() - t0, 2)
        stolen = steal_pct(ticks0, cpu_steal_ticks())
        if stolen is not None:
            meta.setdefault("section_steal_pct", {})[name] = stolen
    text = json.dumps(results, indent=2, sort_keys=False)
    print(text)
    if args.json is not None:
        write_json_atomic(args.json, results, sort_keys=False)
    return 0
