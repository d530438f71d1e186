"""Files that readers never see half-written: write to a temporary name, then rename."""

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
