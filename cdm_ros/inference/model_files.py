"""Find and open the exported model folder (ONNX files, normalisation, model card).

Search order for the folder: an explicit path; $CDM_MODELS_DIR; the ROS share folder
(`ros2 run` after `colcon build`); `<sys.prefix>/share/cdm_ros/models` (a wheel install);
the source checkout's `models/` (editable installs, which skip data_files).
Every problem is reported as a `ModelFileError` that names the file.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import onnxruntime as ort

from cdm_ros.constants import DEVICES
from cdm_ros.observation import Normalization

MODEL_CARD = "model_card.json"
NORMALIZATION = "normalization.json"


def execution_providers(device: str) -> tuple[list[str], str | None]:
    """onnxruntime providers for `device` ("cpu" or "cuda") and, when CUDA was asked for
    but this onnxruntime cannot use it (the CPU wheel, no GPU, no CUDA libraries), the
    one-line reason the CPU is used instead (None otherwise). ValueError for another
    device name."""
    if device not in DEVICES:
        raise ValueError(f"device must be one of {', '.join(DEVICES)}, got {device!r}")
    if device == "cpu":
        return ["CPUExecutionProvider"], None
    available = ort.get_available_providers()
    if "CUDAExecutionProvider" in available:
        return ["CUDAExecutionProvider", "CPUExecutionProvider"], None
    return ["CPUExecutionProvider"], (
        "device cuda: onnxruntime here has no CUDA provider (available: "
        f"{', '.join(available)}; install onnxruntime-gpu on a CUDA machine); running on "
        "the CPU")


class ModelFileError(RuntimeError):
    """A model file is missing or unreadable; the message names it."""


def default_model_dir() -> Path:
    candidates: list[Path] = []
    if os.environ.get("CDM_MODELS_DIR"):
        candidates.append(Path(os.environ["CDM_MODELS_DIR"]))
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("cdm_ros")) / "models")
    except Exception:  # no ament index (plain pip install): fall through
        pass
    candidates.append(Path(sys.prefix) / "share" / "cdm_ros" / "models")
    candidates.append(Path(__file__).resolve().parents[2] / "models")
    for path in candidates:
        if (path / MODEL_CARD).is_file():
            return path
    raise ModelFileError("no exported models found (looked for model_card.json in "
                         + ", ".join(str(c) for c in candidates)
                         + "); set CDM_MODELS_DIR or run `cdm export`")


@dataclass
class ModelFiles:
    """The opened model folder."""

    folder: Path
    card: dict
    normalization: Normalization

    @classmethod
    def open(cls, folder: Path | None = None) -> ModelFiles:
        folder = Path(folder) if folder is not None else default_model_dir()
        card = _read_json(folder / MODEL_CARD)
        try:
            norm = Normalization(**_read_json(folder / NORMALIZATION))
        except TypeError as err:
            raise ModelFileError(f"{folder / NORMALIZATION}: unexpected content ({err})") from err
        return cls(folder, card, norm)

    def session(self, name: str, threads: int = 1,
                providers: list[str] | None = None) -> ort.InferenceSession:
        """An onnxruntime session for `<name>.onnx`. Options, and why: one intra-op
        thread by default (the networks are small; a second thread adds synchronisation
        and tail latency on 2 shared cores, model card `runtime_hint`), one inter-op
        thread and sequential execution (the graphs are chains), every graph
        optimisation (fused at load, nothing at run time), the default memory arena
        (its buffers are reused from call to call at these fixed shapes). providers:
        `execution_providers(...)[0]`, the CPU by default."""
        path = self.folder / f"{name}.onnx"
        if not path.is_file():
            raise ModelFileError(f"{path}: missing (run `cdm export`)")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.log_severity_level = 3
        try:
            return ort.InferenceSession(str(path), opts,
                                        providers=providers or ["CPUExecutionProvider"])
        except Exception as err:  # onnxruntime raises its own exception types
            raise ModelFileError(f"{path}: not a loadable ONNX model ({err})") from err


def _read_json(path: Path) -> dict:
    if not path.is_file():
        raise ModelFileError(f"{path}: missing (run `cdm export`)")
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ModelFileError(f"{path}: unreadable JSON ({err})") from err
