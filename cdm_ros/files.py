"""Files that readers never see half-written (write to a temporary name, then rename), and
paths as reports show them."""

from __future__ import annotations

import json
import os
from pathlib import Path


def write_json_atomic(path: str | os.PathLike, payload: dict, sort_keys: bool = True) -> None:
    """Write JSON via a temporary file and rename, so readers never see half a file
    (sort_keys=False keeps the payload's own key order). The temporary name carries the
    process id: two processes writing one file (e.g. two `cdm train --part` on one OUT)
    never share it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(payload, indent=2, sort_keys=sort_keys, default=float) + "\n")
    os.replace(tmp, path)


def shown_path(path: str | os.PathLike, base: str | os.PathLike | None = None) -> str:
    """`path` as a report names it: relative to `base` (default: the working directory)
    when it lies below it, so a report written in one checkout does not name another's
    absolute folder (`models`, not `/home/me/ws/src/cdm_ros/models`); else absolute."""
    path = Path(path).resolve()
    base = Path.cwd() if base is None else Path(base)
    try:
        return str(path.relative_to(base.resolve()))
    except ValueError:
        return str(path)
