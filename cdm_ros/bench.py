"""``cdm bench``: run the registered benchmark sections and merge their results.

Each section is a function ``run_bench(repeats) -> dict`` in its own module, named in
SECTIONS by a ``"module:function"`` string and imported only when it runs. Its dict
holds the section's own top-level keys (e.g. ``{"qp_us": {"p50": ..., "p99": ...}}``);
the dicts are merged into one, with ``meta`` (machine, load, versions, and per section
its wall time and the share of CPU time the hypervisor stole meanwhile) added, printed
as JSON and written to ``--json F``.

``--only a,b`` runs those sections (default: all); ``--repeats N`` is passed to each
section, which says what it repeats (default: each section's own default). A section
whose module is not in this checkout is skipped with a note (exit status 3 when it
was asked for by ``--only``).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

from cdm_ros import __version__

SECTIONS: dict[str, str] = {
    "qp": "cdm_ros.qp.bench:run_bench",
    "dataset": "cdm_ros.dataset.bench:run_bench",
    "inference": "cdm_ros.inference.bench:run_bench",
    "pipeline": "cdm_ros.nodes.bench:run_bench",
}
"""Section name -> "module:function". Add a section by adding one line here."""

EXIT_NOT_AVAILABLE = 3


class SectionNotAvailable(Exception):
    """The module of a registered section does not exist in this checkout."""


def load_section(name: str):
    """The benchmark function of section `name` (imported now)."""
    module, _, func = SECTIONS[name].partition(":")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and (exc.name == module or module.startswith(exc.name + ".")):
            raise SectionNotAvailable(module) from exc
        raise
    return getattr(mod, func)


def merge(into: dict[str, Any], part: dict[str, Any], section: str) -> None:
    """Add a section's keys; two sections writing the same key is a bug, not a merge."""
    for key, value in part.items():
        if key in into:
            raise ValueError(f"bench section {section!r} repeats the key {key!r}")
        into[key] = value


def percentiles(values: Any, digits: int = 3) -> dict[str, float]:
    """p50 / p99 / mean / n of a 1-D sequence of timings, in the unit they come in."""
    import numpy as np

    v = np.asarray(values, dtype=float)
    return {"p50": round(float(np.percentile(v, 50)), digits),
            "p99": round(float(np.percentile(v, 99)), digits),
            "mean": round(float(v.mean()), digits), "n": len(v)}


def cpu_steal_ticks() -> tuple[int, int] | None:
    """(steal, total) CPU ticks of the whole machine so far, from /proc/stat (Linux).

    On a virtual machine, steal is time the hypervisor gave this machine's CPUs to
    someone else; a tail latency measured while it is high says more about the host
    than about the code. None where /proc/stat does not exist or has no steal column.
    """
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
    except OSError:
        return None
    ticks = [int(f) for f in fields[1:9]]  # user nice system idle iowait irq softirq steal
    return (ticks[7], sum(ticks)) if len(ticks) == 8 else None


def steal_pct(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """Share (%) of the CPU time between two `cpu_steal_ticks` readings that was stolen."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return round(100.0 * (after[0] - before[0]) / (after[1] - before[1]), 2)


def reference_workload() -> float:
    """Milliseconds of a fixed single-threaded workload like the package's hot loops
    (Python over small numpy arrays): the machine's speed at that moment. Every `cdm
    bench` records it per section (`meta.reference_ms`), so that figures from different
    machines, or from one machine under different load, compare as ratios."""
    import numpy as np

    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((13, 13)), rng.standard_normal(13)
    t0 = time.perf_counter()
    acc = 0.0
    for _ in range(20000):
        acc += float((a @ b).sum())
        b = np.tanh(b + 1e-3)
    return (time.perf_counter() - t0) * 1e3


def machine_info() -> dict[str, Any]:
    info: dict[str, Any] = {
        "cdm_ros": __version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    if hasattr(os, "getloadavg"):  # timings on a busy machine are not comparable
        info["load_average_1m"] = round(os.getloadavg()[0], 2)
    return info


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
    skipped = []
    for name in names:
        try:
            func = load_section(name)
        except SectionNotAvailable as exc:
            print(f"cdm bench: section {name!r} not available yet ({exc} is not "
                  f"implemented in this checkout)", file=sys.stderr)
            skipped.append(name)
            continue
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
    if skipped:
        results["meta"]["skipped"] = skipped
    text = json.dumps(results, indent=2, sort_keys=False)
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    return EXIT_NOT_AVAILABLE if skipped and args.only is not None else 0
