"""Helpers for tests and tools that run the nodes as processes over local DDS.

`start_node`/`stop_node`: a node module as a child process (SIGINT to stop, as a user
would), its output in a log file. `Probe`: an rclpy node of the caller's own, on its own
context, spun on demand (publish test input, collect output).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor


def start_node(module: str, log: Path, params: dict | None = None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", module, "--ros-args"]
    for key, value in (params or {}).items():
        if isinstance(value, bool):
            value = "true" if value else "false"
        cmd += ["-p", f"{key}:={value}"]
    out = open(log, "w")  # the child keeps it open
    return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=dict(os.environ))


def stop_node(proc: subprocess.Popen, timeout: float = 20.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


class Probe:
    """An in-test rclpy node on its own context, spun on demand."""

    def __init__(self, name: str) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, condition: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return condition()

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def find_models() -> tuple[str | None, str]:
    """(model folder, "") for tests that need exported models, or (None, why not):
    whatever `default_model_dir()` finds ($CDM_MODELS_DIR, the package share, the
    checkout's models/, where the shipped models are)."""
    from cdm_ros.inference.model_files import ModelFileError, default_model_dir

    try:
        return str(default_model_dir()), ""
    except ModelFileError as err:
        return None, f"no exported models to run cdm_node with: {err}"
