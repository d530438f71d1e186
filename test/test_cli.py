"""The `cdm` command: lazy subcommand table, every subcommand importable, `cdm demo`."""

from __future__ import annotations

import importlib
import subprocess
import sys
import textwrap
from importlib import metadata

import pytest

from cdm_ros import cli

HEAVY_MODULES = ("torch", "mujoco", "pinocchio", "rclpy", "onnxruntime", "proxsuite")


def test_help_lists_every_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for name in cli.SUBCOMMANDS:
        assert name in out, f"`cdm --help` does not list {name!r}:\n{out}"


def test_planned_subcommands_are_registered() -> None:
    assert set(cli.SUBCOMMANDS) >= {
        "generate-robot",
        "dataset",
        "train",
        "export",
        "bench",
        "eval",
        "demo",
        "score",
    }


@pytest.mark.parametrize("name", sorted(cli.SUBCOMMANDS))
def test_every_registered_subcommand_module_has_the_interface(name: str) -> None:
    module = cli.load_subcommand(name)
    assert callable(module.add_arguments) and callable(module.run)


def test_help_is_lazy_and_imports_nothing_heavy() -> None:
    code = textwrap.dedent(
        f"""
        import sys
        from cdm_ros import cli
        try:
            cli.main(["--help"])
        except SystemExit as exc:
            assert exc.code == 0, exc.code
        print(sorted(m for m in {HEAVY_MODULES!r} if m in sys.modules))
        """
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[]", proc.stdout


def test_broken_import_inside_a_subcommand_module_propagates(
    tmp_path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "cdm_test_broken_subcommand.py").write_text(
        "import cdm_test_dependency_that_does_not_exist\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(
        cli.SUBCOMMANDS,
        "broken",
        cli.Subcommand("cdm_test_broken_subcommand", "test only"),
    )
    with pytest.raises(
        ModuleNotFoundError, match="cdm_test_dependency_that_does_not_exist"
    ):
        cli.main(["broken"])


def test_subcommand_module_interface(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "cdm_test_echo_subcommand.py").write_text(
        textwrap.dedent(
            """
            def add_arguments(parser):
                parser.add_argument("--value", type=int, required=True)

            def run(args):
                return args.value
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    monkeypatch.setitem(
        cli.SUBCOMMANDS, "echo", cli.Subcommand("cdm_test_echo_subcommand", "test only")
    )
    assert cli.main(["echo", "--value", "7"]) == 7


def test_unknown_command_is_a_usage_error() -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["no-such-command"])
    assert exit_info.value.code == 2


def test_no_command_prints_help_and_returns_2(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert cli.main([]) == 2
    assert "usage: cdm" in capsys.readouterr().err


def test_demo_exits_0() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "cdm_ros.cli", "demo", "--duration", "1"],
        check=False,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    assert "cdm demo: pipeline stages" in proc.stdout
    assert "robot" in proc.stdout


def test_console_scripts_resolve() -> None:
    """Every installed console script of cdm_ros points at an importable main()."""
    try:
        dist = metadata.distribution("cdm_ros")
    except metadata.PackageNotFoundError:
        pytest.skip("cdm_ros is not installed in this environment (pip install -e .)")
    scripts = {ep.name: ep for ep in dist.entry_points if ep.group == "console_scripts"}
    assert set(scripts) >= {
        "cdm",
        "sim_driver_node",
        "dob_node",
        "cdm_node",
        "qp_checker_node",
        "composed_node",
    }
    for ep in scripts.values():
        assert callable(ep.load()), ep
