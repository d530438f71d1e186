"""Dataset shards on disk: format, atomic writing, reading.

A dataset folder holds `shard_NNNNN.npz` files and a `manifest.json`. Shard k holds the
samples of trajectories [k * per_shard, (k + 1) * per_shard); each is an uncompressed
NumPy .npz with one array per field of SAMPLE_FIELDS (leading axis: sample) plus `meta`,
a JSON string (format version, seed, trajectory range, sample count).

Writes are atomic: a shard is written to `shard_NNNNN.npz.tmp` and renamed into place
after it is complete and re-read, so a killed run never leaves a file that reads as a
valid shard; `*.tmp` files are ignored and overwritten on resume.

Memory mapping: `np.savez` stores its members uncompressed (ZIP_STORED), so each field's
.npy lies byte for byte inside the shard file. `shard_layout` finds where (the zip's local
header, then the .npy header) without reading the data, and training maps the arrays
there (`cdm_ros.model.data`): the same files, no conversion, no copy.
"""

from __future__ import annotations

import json
import os
import struct
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORMAT_VERSION = 1

SAMPLE_FIELDS: dict[str, str] = {
    "wrench": "(N, 60, 13) float32: DOB estimate W_ext_hat over the window, oldest first",
    "wrench_true": "(N, 13) float32: eq. (1) of the true contacts at the window's end",
    "q": "(N, 7) float32 rad: joint angles at the window's end",
    "link_pos": "(N, 7, 3) float32 m: link frame origins, base_link",
    "link_quat": "(N, 7, 4) float32: link orientations (w, x, y, z)",
    "contact_points": "(N, 2, 3) float32 m: contacts active at the end, base_link; NaN pad",
    "contact_forces": "(N, 2, 3) float32 N: their forces, base_link; NaN pad",
    "contact_normals": "(N, 2, 3) float32: outward surface normals there; NaN pad",
    "contact_links": "(N, 2) int8: link ids 0..6 of those contacts; -1 pad",
    "n_contacts": "(N,) int8: number of contacts at the window's end (1 or 2)",
    "first_contact": "(N, 3) float32 m: the first contact r_{t,1}, base_link",
    "state": "(N,) int8: 0 single, 1 trans_dual, 2 steady_dual",
    "trajectory": "(N,) int64: global trajectory index (seeded by it)",
    "step": "(N,) int16: index of the window's last sample within the trajectory",
}


OPTIONAL_FIELDS: dict[str, str] = {
    "onset_step": "(N,) int16: the latest contact onset at or before the window's end "
                  "(absent from datasets made before it was recorded: onsets 0 and 150)",
}
"""Fields read when a shard has them."""


def shard_path(folder: Path, index: int) -> Path:
    return Path(folder) / f"shard_{index:05d}.npz"


def write_shard(path: Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """Write atomically; raises if the arrays don't match SAMPLE_FIELDS."""
    missing = set(SAMPLE_FIELDS) - set(arrays)
    if missing:
        raise ValueError(f"shard is missing fields {sorted(missing)}")
    n = {len(v) for v in arrays.values()}
    if len(n) != 1:
        raise ValueError(f"fields have different sample counts: {n}")
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    meta = {**meta, "format_version": FORMAT_VERSION, "samples": n.pop()}
    with open(tmp, "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), **arrays)
        f.flush()
        os.fsync(f.fileno())
    read_shard(tmp)  # refuse to publish something that does not read back
    os.replace(tmp, path)


def read_shard(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """Load one shard: (arrays by field, meta). Raises ValueError if it is not valid."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in SAMPLE_FIELDS}
            arrays.update({k: z[k] for k in OPTIONAL_FIELDS if k in z.files})
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise ValueError(f"{path}: not a valid shard ({err})") from err
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: format version {meta.get('format_version')}, "
                         f"expected {FORMAT_VERSION}")
    return arrays, meta


def is_valid_shard(path: Path) -> bool:
    try:
        read_shard(path)
    except ValueError:
        return False
    return True


def list_shards(folder: Path) -> list[Path]:
    """The finished shards of a dataset folder, in index order."""
    return sorted(Path(folder).glob("shard_*.npz"))


def load_dataset(folder: Path, fields: tuple[str, ...] | None = None
                 ) -> dict[str, np.ndarray]:
    """Concatenate all shards of a folder (optionally only some fields)."""
    shards = list_shards(folder)
    if not shards:
        raise FileNotFoundError(f"no shards in {folder} (run `cdm dataset --out {folder}`)")
    parts = [read_shard(p)[0] for p in shards]
    keys = fields or (*SAMPLE_FIELDS, *(k for k in OPTIONAL_FIELDS
                                        if all(k in p for p in parts)))
    return {k: np.concatenate([p[k] for p in parts]) for k in keys}


@dataclass(frozen=True)
class MemberLayout:
    """Where one field's array lies inside a shard file (a stored .npz member)."""

    offset: int
    """Bytes from the start of the shard file to the array's first element."""
    dtype: np.dtype
    shape: tuple[int, ...]
    fortran_order: bool

    @property
    def nbytes(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64)) * self.dtype.itemsize


_LOCAL_HEADER = struct.Struct("<4s22xHH")
"""A zip local file header: signature, 22 bytes we skip, name length, extra length."""


def _member_layout(f, info: zipfile.ZipInfo) -> MemberLayout:
    """The layout of the .npy stored as zip member `info` of the open file `f`."""
    if info.compress_type != zipfile.ZIP_STORED:
        raise ValueError(f"member {info.filename} is compressed: it cannot be memory-mapped")
    f.seek(info.header_offset)
    signature, name_len, extra_len = _LOCAL_HEADER.unpack(f.read(_LOCAL_HEADER.size))
    if signature != b"PK\x03\x04":
        raise ValueError(f"member {info.filename}: no local file header")
    f.seek(info.header_offset + _LOCAL_HEADER.size + name_len + extra_len)
    version = np.lib.format.read_magic(f)
    read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                   else np.lib.format.read_array_header_2_0)
    shape, fortran_order, dtype = read_header(f)
    if dtype.hasobject:
        raise ValueError(f"member {info.filename}: object arrays cannot be mapped")
    return MemberLayout(f.tell(), dtype, tuple(shape), bool(fortran_order))


def shard_layout(path: Path, fields: tuple[str, ...]) -> tuple[dict[str, MemberLayout], dict]:
    """(layout of each of `fields`, meta) of one shard, reading only its headers.

    Raises ValueError if the file is not a valid shard of this format, lacks a field, or
    stores one compressed (the writer never does).
    """
    try:
        with open(path, "rb") as f, zipfile.ZipFile(f) as z:
            meta = json.loads(str(np.load(z.open("meta.npy"), allow_pickle=False)))
            members = {info.filename[:-4]: info for info in z.infolist()}
            layout = {k: _member_layout(f, members[k]) for k in fields}
    except (OSError, KeyError, EOFError, zipfile.BadZipFile, struct.error) as err:
        raise ValueError(f"{path}: not a valid shard ({err!r})") from err
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from err
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: format version {meta.get('format_version')}, "
                         f"expected {FORMAT_VERSION}")
    return layout, meta
