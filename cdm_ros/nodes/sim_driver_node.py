"""Simulated Gen3 driver: MuJoCo with scripted contacts -> /joint_states, /base_ft (1 kHz)."""

from __future__ import annotations

import sys

NODE_NAME = "sim_driver_node"
PLACEHOLDER = True
"""Marks this module as the stub of issue 2; `cdm demo` reports the node as missing."""


def main(args: list[str] | None = None) -> int:
    """Entry point (placeholder until the runtime lands): exits with status 2."""
    print(f"{NODE_NAME}: not implemented yet; see issue 5 (runtime)", file=sys.stderr)
    sys.exit(2)


if __name__ == "__main__":
    main()
