"""`cdm bench`: sections run lazily and merge into one JSON; the "qp" section's keys."""

from __future__ import annotations

import json
import textwrap

import pytest

from cdm_ros import cli
from cdm_ros.bench import cli as bench
from cdm_ros.bench import timing


@pytest.fixture
def fake_sections(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "cdm_test_bench_a.py").write_text(textwrap.dedent("""
        def run_bench(repeats=5):
            return {"a_us": {"p50": 1.0, "repeats": repeats}}
        """))
    (tmp_path / "cdm_test_bench_b.py").write_text(textwrap.dedent("""
        def run_bench(repeats=7):
            return {"b_us": {"p50": 2.0, "repeats": repeats}}
        def clash(repeats=1):
            return {"a_us": {}}
        """))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(bench, "SECTIONS", {
        "a": "cdm_test_bench_a:run_bench", "b": "cdm_test_bench_b:run_bench",
        "clash": "cdm_test_bench_b:clash"})


def test_sections_merge_into_one_json(fake_sections, tmp_path, capsys) -> None:
    out = tmp_path / "sub" / "bench.json"
    assert cli.main(["bench", "--only", "a,b", "--json", str(out)]) == 0
    written = json.loads(out.read_text())
    assert written["a_us"] == {"p50": 1.0, "repeats": 5}  # the section's own default
    assert written["b_us"] == {"p50": 2.0, "repeats": 7}
    assert set(written["meta"]["section_seconds"]) == {"a", "b"}
    assert json.loads(capsys.readouterr().out) == written  # printed too
    assert cli.main(["bench", "--only", "b", "--repeats", "3", "--json", str(out)]) == 0
    written = json.loads(out.read_text())
    assert written["b_us"]["repeats"] == 3 and "a_us" not in written


def test_unknown_and_clashing_sections_are_refused(fake_sections, capsys) -> None:
    assert cli.main(["bench", "--only", "nope"]) == 2
    assert "unknown section" in capsys.readouterr().err
    with pytest.raises(ValueError, match="a_us"):
        cli.main(["bench", "--only", "a,clash"])


def test_qp_section_reports_latency_percentiles() -> None:
    from cdm_ros.bench.qp import run_bench

    result = run_bench(repeats=1, n_problems=8)
    for key in ("qp_us", "qp_cpu_us", "qp_proxsuite_us", "qp_reference_us",
                "qp_batch64_us", "qp_project64_us", "qp_score64_us"):
        assert 0.0 < result[key]["p50"] <= result[key]["p99"], key
    assert result["qp_us"]["n"] == 8
    assert result["qp_us"]["nc1"]["n"] == result["qp_us"]["nc2"]["n"] == 4
    assert bench.SECTIONS["qp"] == "cdm_ros.bench.qp:run_bench"


def test_steal_share_is_the_stolen_fraction_of_the_ticks_between_readings() -> None:
    assert bench.steal_pct((10, 1000), (35, 1100)) == 25.0
    assert bench.steal_pct(None, (35, 1100)) is None
    assert bench.steal_pct((10, 1000), (10, 1000)) is None  # no time passed
    ticks = bench.cpu_steal_ticks()
    if ticks is not None:  # Linux
        assert 0 <= ticks[0] <= ticks[1]


def test_percentiles_of_known_values() -> None:
    stats = timing.percentiles(list(range(1, 102)), digits=2)
    assert stats == {"p50": 51.0, "p99": 100.0, "mean": 51.0, "n": 101}
