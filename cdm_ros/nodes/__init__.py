"""ROS 2 node entry points of cdm_ros (console scripts declared in setup.py).

A node's process imports this package before anything heavy (rclpy, numpy, onnxruntime,
pinocchio: most of its first half second). When this process is a node (a console
script named like one, `python -m cdm_ros.nodes.<node>` or `-m cdm_ros.nodes.recorder_node`),
a SIGINT or SIGTERM that arrives while it is still importing ends it at once with status
0: nothing has started that needs stopping, and Python's default would print a
KeyboardInterrupt traceback from whichever import it hit. `common.run_node` installs its
own handlers (stop flag, orderly shutdown) before rclpy.init. Any other importer (tests,
`cdm demo`, `cdm score`) keeps Python's default handling.
"""

from __future__ import annotations

import os
import signal
import sys

NODE_EXECUTABLES = frozenset({"sim_driver_node", "dob_node", "cdm_node", "qp_checker_node",
                              "composed_node"})
NODE_MODULES_PREFIX = "cdm_ros.nodes."
RECORDER_MODULE = "cdm_ros.nodes.recorder_node"


def started_as_node(argv0: str | None = None, orig_argv: list[str] | None = None) -> bool:
    """Whether this process runs one of the nodes (see the module docstring)."""
    argv0 = sys.argv[0] if argv0 is None else argv0
    orig = list(getattr(sys, "orig_argv", []) if orig_argv is None else orig_argv)
    if os.path.basename(argv0) in NODE_EXECUTABLES:
        return True
    if "-m" in orig[:-1]:
        module = orig[orig.index("-m") + 1]
        return module.startswith(NODE_MODULES_PREFIX) or module == RECORDER_MODULE
    return False


def _exit_quietly(signum: int, frame) -> None:
    os._exit(0)  # before the node exists: no files open for writing, nothing to flush


if started_as_node():
    for _sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_sig, _exit_quietly)
