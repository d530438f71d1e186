"""cdm_node with missing or corrupt model files or a bad sampler: a startup error, exit 1."""

from __future__ import annotations

import json
import subprocess
import sys


def _start(model_dir) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "cdm_ros.nodes.cdm_node", "--ros-args", "-p",
         f"model_dir:={model_dir}"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)


def test_missing_and_corrupt_model_files(tmp_path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    bad_card = tmp_path / "bad_card"
    bad_card.mkdir()
    (bad_card / "model_card.json").write_text("{not json")
    bad_onnx = tmp_path / "bad_onnx"
    bad_onnx.mkdir()
    (bad_onnx / "model_card.json").write_text("{}")
    (bad_onnx / "normalization.json").write_text(json.dumps(
        {"wrench_mean": [0.0] * 13, "wrench_std": [1.0] * 13, "point_mean": [0.0] * 3,
         "point_std": 1.0}))
    (bad_onnx / "encoder.onnx").write_bytes(b"this is not an onnx model")
    cases = {
        empty: f"{empty / 'model_card.json'}: missing",
        bad_card: f"{bad_card / 'model_card.json'}: unreadable JSON",
        bad_onnx: f"{bad_onnx / 'encoder.onnx'}: not a loadable ONNX model",
    }
    procs = {folder: _start(folder) for folder in cases}  # in parallel: ~3 s each
    for folder, expected in cases.items():
        out, _ = procs[folder].communicate(timeout=120)
        assert procs[folder].returncode == 1, out
        assert "cdm: error: model files: " in out and expected in out, out


def test_bad_ddim_tail_is_a_startup_error() -> None:
    """A tail the sampler refuses (not below the last uniform step) stops the node with
    the sampler's message."""
    bad = subprocess.Popen(
        [sys.executable, "-m", "cdm_ros.nodes.cdm_node", "--ros-args", "-p",
         "ddim_tail:=[200, 20]"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out, _ = bad.communicate(timeout=120)
    assert bad.returncode == 1, out
    assert "cdm: error: tail must descend strictly" in out, out
