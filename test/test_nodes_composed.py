"""composed_node (dob_node + cdm_node [+ qp_checker_node] in one process) from the
command line: its help lists every node's parameters, and a node that cannot start
stops the process with that node's one-line error, exit 1.

The composed pipeline running over DDS: test_integration_nodes.py (composition
dob_cdm_qp), where the clouds are checked to come from the published DOB estimates.
"""

from __future__ import annotations

import subprocess
import sys

MODULE = "cdm_ros.nodes.composed_node"


def test_help_lists_the_parameters_of_every_composed_node() -> None:
    out = subprocess.run([sys.executable, "-m", MODULE, "--help"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("usage: ") and "--qp-checker" in out.stdout
    for node, parameter in (("dob", "gain_joint"), ("cdm", "cycle_budget_s"),
                            ("qp_checker", "top_m")):
        assert f"Node name '{node}'" in out.stdout and f"  {parameter} (" in out.stdout


def test_a_node_that_cannot_start_stops_the_process_with_its_error(tmp_path) -> None:
    """cdm_node without model files: its error line, exit 1, no traceback; a typo in a
    flag is exit 2."""
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = subprocess.run([sys.executable, "-m", MODULE, "--qp-checker", "--ros-args", "-p",
                           f"model_dir:={empty}"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert f"composed_node: error: model files: {empty / 'model_card.json'}: missing" in \
        proc.stderr
    assert "Traceback" not in proc.stderr
    typo = subprocess.run([sys.executable, "-m", MODULE, "--qp-cheker"], capture_output=True,
                          text=True, timeout=60)
    assert typo.returncode == 2 and "unknown argument '--qp-cheker'" in typo.stderr
