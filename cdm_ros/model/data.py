"""Training windows (in memory, memory-mapped or streamed from the dataset's shards) and
the per-batch inputs and targets built from them.

A `WindowData` holds the dataset fields the networks need (`dataset.shards`
SAMPLE_FIELDS) by name; batches are drawn by index and converted with the one
observation layout (`observation.global_features`) and the one point normalisation
(`observation.Normalization`).

How the windows are read (`WindowData.load(folder, read)`; the values, hence the trained
weights, are the same in every mode):
- `memory`: every field of every shard read into this process (fastest per batch; a
  process holds the whole dataset, and a few times that at its peak while the shards
  are concatenated and split: docs/eval/settings.md#data-read-modes);
- `mmap`: each shard file mapped read-only. The shards are uncompressed .npz files, so
  each field's .npy lies as is inside its shard (`shards.shard_layout`) and a batch
  copies its rows out by fancy indexing. The pages live in the page cache, shared by
  every process of the machine (the ranks of a node hold one copy) and reclaimable, but
  the kernel counts those a process has touched in its RSS while they stay mapped, and
  on a kernel with large page-cache folios one row read maps 1-2 MB around it: RSS then
  grows towards the part of the dataset training has touched;
- `stream`: each batch's rows read with pread from the shard files (one call per row, or
  per run of consecutive rows): nothing stays mapped, so a process's RSS is bounded by
  its batch whatever the dataset's size; the page cache still caches the files.
In `mmap` and `stream` a process holds per window only the `state` label (1 byte:
validation compares whole columns), for subsets (train/held-out split, a rank's share)
runs of rows (16 bytes per run: about one per held-out trajectory), per shard its layout
and open file (a few kB; at most `max_open` at once); whole-column scans (split,
trajectory count) go in chunks of SCAN_CHUNK windows. A `WindowData` built from
in-memory arrays (tests) is indexed the same way.

Targets (paper, "Dataset of CDM"): X_t^[0] (P, 3) duplicates the contact points r_t in
normalised coordinates: n_c = 1 -> every point is r_1; n_c = 2 -> points alternate
r_1, r_2, r_1, ... (P even gives half each).
"""

from __future__ import annotations

import mmap
import os
import resource
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from cdm_ros.constants import CONTACT_STATES, STATE_SINGLE
from cdm_ros.dataset.shards import MemberLayout, list_shards, load_dataset, shard_layout
from cdm_ros.model.features import quat_to_rotation
from cdm_ros.observation import Normalization, global_features

FIELDS: tuple[str, ...] = ("wrench", "q", "link_pos", "link_quat", "contact_points",
                           "n_contacts", "state", "trajectory")
"""The dataset fields training reads (the others stay on disk)."""

IN_MEMORY_FIELDS: tuple[str, ...] = ("state",)
"""Fields read whole into memory (1 byte a window): validation compares whole columns."""

NORM_MAX_WINDOWS = 50_000
"""Normalisation statistics are computed over at most this many windows (a seeded
subset: the statistics are then exact to well below their own spread)."""

SCAN_CHUNK = 1 << 16
"""Windows per chunk when a whole column is scanned (split, counts); at most 2**16
(offsets within a chunk are kept as uint16)."""

READ_MODES: tuple[str, ...] = ("memory", "mmap", "stream")
"""How `WindowData.load` reads the shards (see the module docstring)."""


# --- rows ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class RowSet:
    """Sorted runs of rows of a store; position i of the set is its i-th row."""

    starts: np.ndarray
    """(m,) int64: first row of each run."""
    before: np.ndarray
    """(m + 1,) int64: positions before each run; before[-1] is the set's length."""

    @classmethod
    def range(cls, n: int) -> RowSet:
        return cls(np.zeros(1, np.int64), np.array([0, n], np.int64))

    def __len__(self) -> int:
        return int(self.before[-1])

    def rows(self, positions: np.ndarray) -> np.ndarray:
        """Store rows (int64, positions' shape) at `positions` of this set."""
        positions = np.asarray(positions, np.int64)
        if positions.size and (positions.min() < 0 or positions.max() >= len(self)):
            raise IndexError(f"positions outside 0..{len(self) - 1}")
        run = np.searchsorted(self.before, positions, side="right") - 1
        return self.starts[run] + positions - self.before[run]


class _Runs:
    """Sorted rows, added chunk by chunk, kept as runs (what a RowSet is built from)."""

    def __init__(self) -> None:
        self.starts: list[np.ndarray] = []
        self.lengths: list[np.ndarray] = []

    def add(self, rows: np.ndarray) -> None:
        if len(rows):
            cut = np.flatnonzero(np.diff(rows) != 1) + 1
            self.starts.append(rows[np.r_[0, cut]].astype(np.int64))
            self.lengths.append(np.diff(np.r_[0, cut, len(rows)]).astype(np.int64))

    def rowset(self) -> RowSet:
        if not self.starts:
            return RowSet(np.zeros(0, np.int64), np.zeros(1, np.int64))
        start, length = np.concatenate(self.starts), np.concatenate(self.lengths)
        # a run that continues across chunks is one run
        first = np.flatnonzero(np.r_[True, start[1:] != start[:-1] + length[:-1]])
        return RowSet(start[first], np.r_[0, np.cumsum(np.add.reduceat(length, first))])


# --- storage ------------------------------------------------------------------------------
def _open_file_budget(wanted: int) -> int:
    """How many shard files may stay open: each holds a file descriptor (a map holds
    CPython's duplicate), so raise the soft limit to the hard one and leave room for the
    rest of the process (torch, sockets of torch.distributed)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != resource.RLIM_INFINITY and (hard == resource.RLIM_INFINITY or soft < hard):
        target = wanted + 1024 if hard == resource.RLIM_INFINITY else min(hard, wanted + 1024)
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (max(soft, target), hard))
            soft = max(soft, target)
        except (ValueError, OSError):
            pass
    limit = wanted if soft == resource.RLIM_INFINITY else soft - 512
    return max(8, min(wanted, limit, 16_384))  # 16k: far below vm.max_map_count (65530)


class ShardStore:
    """The shards of a dataset folder, read on demand: rows of a field by global row.

    Rows are numbered across shards in file order. `reader` "mmap" copies rows out of
    read-only maps of the shard files, "pread" reads them with pread (no maps); either
    way reads return copies, and the files are opened on first use and kept (least
    recently used closed first beyond `max_open`). The last rows read of each field are
    remembered: a batch asks for some fields twice (contact points, link poses).
    """

    def __init__(self, paths: list[Path], fields: tuple[str, ...], reader: str) -> None:
        if reader not in ("mmap", "pread"):
            raise ValueError(f"reader {reader!r}: mmap or pread")
        self.paths = [Path(p) for p in paths]
        self.fields, self.reader = fields, reader
        self.layouts = [shard_layout(p, fields)[0] for p in self.paths]
        counts = []
        for path, layout in zip(self.paths, self.layouts):
            n = {lay.shape[0] for lay in layout.values()}
            if len(n) != 1:
                raise ValueError(f"{path}: fields have different sample counts {n}")
            counts.append(n.pop())
        self.offsets = np.r_[0, np.cumsum(counts)].astype(np.int64)
        first = self.layouts[0]
        self.row_shape = {k: first[k].shape[1:] for k in fields}
        self.dtype = {k: first[k].dtype for k in fields}
        for path, layout in zip(self.paths, self.layouts):
            for k in fields:
                if (layout[k].shape[1:], layout[k].dtype) != (self.row_shape[k], self.dtype[k]):
                    raise ValueError(f"{path}: field {k} is {layout[k].dtype}"
                                     f"{layout[k].shape[1:]}, the first shard's "
                                     f"{self.dtype[k]}{self.row_shape[k]}")
                if reader == "pread" and layout[k].fortran_order:
                    raise ValueError(f"{path}: field {k} is in Fortran order")
        self._field_offset = {k: np.array([lay[k].offset for lay in self.layouts], np.int64)
                              for k in fields}
        self.max_open = _open_file_budget(len(self.paths))
        self._open: OrderedDict[int, _OpenShard] = OrderedDict()
        self._last: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def _shard(self, s: int) -> _OpenShard:
        if s in self._open:
            self._open.move_to_end(s)
            return self._open[s]
        while len(self._open) >= self.max_open:
            self._open.popitem(last=False)[1].close()
        self._open[s] = _OpenShard(self.paths[s], self.layouts[s], self.reader == "mmap")
        return self._open[s]

    def take(self, field: str, rows: np.ndarray) -> np.ndarray:
        """Rows (n, *row shape) of `field` at store rows `rows` (any order), a copy."""
        rows = np.asarray(rows, np.int64).reshape(-1)
        last = self._last.get(field)
        if last is not None and np.array_equal(last[0], rows):
            return last[1].copy()
        out = np.empty((len(rows), *self.row_shape[field]), self.dtype[field])
        if len(rows):
            shard = np.searchsorted(self.offsets, rows, side="right") - 1
            local = rows - self.offsets[shard]
            order = np.lexsort((local, shard))  # by shard, then position in the file
            read = self._read_mapped if self.reader == "mmap" else self._read_streamed
            out[order] = read(field, shard[order], local[order])
        self._last[field] = (rows.copy(), out.copy())
        return out

    def _read_mapped(self, field: str, shard: np.ndarray, local: np.ndarray) -> np.ndarray:
        """Rows at (shard, local) (sorted) of `field`, copied out of the maps."""
        out = np.empty((len(shard), *self.row_shape[field]), self.dtype[field])
        cuts = np.flatnonzero(np.diff(shard)) + 1
        for a, b in zip(np.r_[0, cuts].tolist(), np.r_[cuts, len(shard)].tolist()):
            out[a:b] = self._shard(int(shard[a])).views[field][local[a:b]]
        return out

    def _read_streamed(self, field: str, shard: np.ndarray, local: np.ndarray) -> np.ndarray:
        """Rows at (shard, local) (sorted) of `field`, read with one pread per run of
        consecutive rows (the Python loop is the cost: a few microseconds a run)."""
        out = np.empty((len(shard), *self.row_shape[field]), self.dtype[field])
        row_bytes = out.itemsize * int(np.prod(self.row_shape[field], dtype=np.int64))
        buf = memoryview(out.reshape(-1).view(np.uint8))
        cut = np.flatnonzero((np.diff(shard) != 0) | (np.diff(local) != 1)) + 1
        first, end = np.r_[0, cut], np.r_[cut, len(shard)]
        where = self._field_offset[field][shard[first]] + local[first] * row_bytes
        for a, b, s, offset in zip(first.tolist(), end.tolist(), shard[first].tolist(),
                                   where.tolist()):
            want = (b - a) * row_bytes
            got = os.preadv(self._shard(s).fd, [buf[a * row_bytes:b * row_bytes]], offset)
            if got != want:
                raise OSError(f"{self.paths[s]}: short read of {field} ({got} of {want} bytes)")
        return out


class _OpenShard:
    """One open shard file: a descriptor (pread), or a read-only map and its arrays."""

    def __init__(self, path: Path, layout: dict[str, MemberLayout], mapped: bool) -> None:
        self.fd = os.open(path, os.O_RDONLY)
        self.map: mmap.mmap | None = None
        self.views: dict[str, np.ndarray] = {}
        if mapped:
            self.map = mmap.mmap(self.fd, 0, access=mmap.ACCESS_READ)
            os.close(self.fd)  # the map keeps its own descriptor
            self.fd = -1
            if hasattr(self.map, "madvise"):
                self.map.madvise(mmap.MADV_RANDOM)  # scattered rows: no read-ahead
            self.views = {k: _view(self.map, lay) for k, lay in layout.items()}

    def close(self) -> None:
        self.views.clear()  # no array may point into a map that is closed
        if self.map is not None:
            self.map.close()
        if self.fd >= 0:
            os.close(self.fd)


def _view(mm: mmap.mmap, lay: MemberLayout) -> np.ndarray:
    """The array `lay` describes, over the map (read-only, no copy)."""
    count = int(np.prod(lay.shape, dtype=np.int64))
    flat = np.frombuffer(mm, lay.dtype, count, lay.offset)
    return flat.reshape(lay.shape[::-1]).T if lay.fortran_order else flat.reshape(lay.shape)


class MappedColumn:
    """One field of a `ShardStore` at the rows of a `RowSet`: indexing reads (copies).

    (Mapped or streamed: the name is the store's business.)"""

    def __init__(self, store: ShardStore, field: str, rows: RowSet) -> None:
        self.store, self.field, self.rowset = store, field, rows

    def __len__(self) -> int:
        return len(self.rowset)

    @property
    def shape(self) -> tuple[int, ...]:
        return (len(self), *self.store.row_shape[self.field])

    @property
    def dtype(self) -> np.dtype:
        return self.store.dtype[self.field]

    @property
    def ndim(self) -> int:
        return len(self.shape)

    def with_rows(self, rows: RowSet) -> MappedColumn:
        return MappedColumn(self.store, self.field, rows)

    def __getitem__(self, key) -> np.ndarray:
        """Rows by int, slice, bool mask or integer array; a tuple indexes those rows
        further (`col[idx, 0]` is `col[idx][:, 0]`)."""
        if isinstance(key, tuple):
            head, rest = key[0], key[1:]
            picked = self[head]
            return picked[rest] if np.ndim(head) == 0 else picked[(slice(None), *rest)]
        if isinstance(key, slice):
            return self[np.arange(*key.indices(len(self)))]
        if np.ndim(key) == 0:
            i = int(key)
            return self[np.array([i + len(self) if i < 0 else i])][0]
        key = np.asarray(key)
        if key.dtype == bool:
            key = np.flatnonzero(key)
        positions = key.astype(np.int64, copy=False)
        return self.store.take(self.field, self.rowset.rows(positions)).reshape(
            *key.shape, *self.store.row_shape[self.field])

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        """The whole column in memory (what a mapped column is there to avoid)."""
        whole = np.concatenate([self[a:b] for a, b in _chunk_bounds(len(self))]
                               or [self[0:0]])
        return whole if dtype is None else whole.astype(dtype)


def _chunk_bounds(n: int, chunk: int = SCAN_CHUNK) -> list[tuple[int, int]]:
    return [(a, min(a + chunk, n)) for a in range(0, n, chunk)]


# --- windows ------------------------------------------------------------------------------
@dataclass
class WindowData:
    """Dataset windows: columns by field name (leading axis: window), see FIELDS; each an
    in-memory array or a `MappedColumn` (the same indexing)."""

    arrays: dict[str, np.ndarray | MappedColumn]

    @classmethod
    def load(cls, folder: Path, read: str = "memory") -> WindowData:
        """The windows of the shards of `folder`, read as `read` says (READ_MODES)."""
        if read not in READ_MODES:
            raise ValueError(f"read {read!r}: one of {READ_MODES}")
        if read == "memory":
            return cls(load_dataset(Path(folder), FIELDS))
        shards = list_shards(Path(folder))
        if not shards:
            raise FileNotFoundError(f"no shards in {folder} (run `cdm dataset --out {folder}`)")
        store = ShardStore(shards, FIELDS, "mmap" if read == "mmap" else "pread")
        everything = RowSet.range(len(store))
        columns = {k: MappedColumn(store, k, everything) for k in FIELDS}
        for k in IN_MEMORY_FIELDS:
            columns[k] = np.asarray(columns[k])
        return cls(columns)

    def __len__(self) -> int:
        return len(self.arrays["state"])

    def subset(self, index: np.ndarray) -> WindowData:
        """The windows at positions `index` (sorted ascending where any column is
        mapped: its rows become runs)."""
        index = np.asarray(index, np.int64)
        if len(index) > 1 and (np.diff(index) < 0).any():
            if any(isinstance(c, MappedColumn) for c in self.arrays.values()):
                raise ValueError("a subset of mapped windows needs sorted positions")
            return replace(self, arrays={k: v[index] for k, v in self.arrays.items()})

        def pick(a: int, b: int) -> np.ndarray:
            lo, hi = np.searchsorted(index, (a, b))
            return index[lo:hi] - a

        return self._select(pick)

    def shard(self, rank: int, world: int) -> WindowData:
        """Rank `rank`'s share of `world` disjoint contiguous blocks of the windows (their
        sizes differ by at most one): a rank of distributed training draws from it."""
        if not 0 <= rank < world:
            raise ValueError(f"rank {rank} of a world of {world}")
        n = len(self)
        lo, hi = rank * n // world, (rank + 1) * n // world
        return self._select(lambda a, b: np.arange(max(a, lo), min(b, hi)) - a)

    def _select(self, pick: Callable[[int, int], np.ndarray]) -> WindowData:
        """The windows pick(a, b) chooses in each chunk [a, b) (sorted, relative to a),
        in one pass over the chunks: mapped columns become row runs, in-memory ones are
        copied into one array each (as v[index] would; the picks are kept as 2-byte
        offsets within their chunk, no whole-column int64 index)."""
        mapped = {id(c.rowset): c.rowset for c in self.arrays.values()
                  if isinstance(c, MappedColumn)}  # the mapped columns share one, usually
        runs = {key: _Runs() for key in mapped}
        bounds = _chunk_bounds(len(self))
        picks = []
        for a, b in bounds:
            chosen = pick(a, b)
            picks.append(chosen.astype(np.uint16))
            for key, rowset in mapped.items():
                runs[key].add(rowset.rows(chosen + a))
        rowsets = {key: r.rowset() for key, r in runs.items()}
        total = sum(len(c) for c in picks)
        out: dict[str, np.ndarray | MappedColumn] = {}
        for k, col in self.arrays.items():
            if isinstance(col, MappedColumn):
                out[k] = col.with_rows(rowsets[id(col.rowset)])
                continue
            out[k] = np.empty((total, *col.shape[1:]), col.dtype)
            at = 0
            for chosen, (a, b) in zip(picks, bounds):
                out[k][at:at + len(chosen)] = col[a:b][chosen]
                at += len(chosen)
        return replace(self, arrays=out)

    def column_chunks(self, field: str) -> Iterator[np.ndarray]:
        """The column `field` in chunks of SCAN_CHUNK windows, in order."""
        col = self.arrays[field]
        for a, b in _chunk_bounds(len(self)):
            yield col[a:b]

    def trajectory_ids(self) -> np.ndarray:
        """Sorted distinct trajectory ids (chunk by chunk: memory per trajectory)."""
        ids = [np.unique(c) for c in self.column_chunks("trajectory")]
        return np.unique(np.concatenate(ids)) if ids else np.zeros(0, np.int64)

    def split_by_trajectory(self, fraction: float, seed: int) -> tuple[WindowData, WindowData]:
        """(train, held-out): a random `fraction` of trajectories (seeded) is held out,
        so no held-out window shares a trajectory with a training window."""
        ids = self.trajectory_ids()
        rng = np.random.default_rng(seed)
        n_out = max(1, round(fraction * len(ids)))
        held = rng.choice(ids, size=n_out, replace=False)
        col = self.arrays["trajectory"]

        def chooser(held_out: bool) -> Callable[[int, int], np.ndarray]:
            return lambda a, b: np.flatnonzero(np.isin(col[a:b], held) == held_out)

        return self._select(chooser(False)), self._select(chooser(True))

    def summary(self) -> dict:
        """Counts for logs and the model card."""
        states, counts = np.unique(self.arrays["state"], return_counts=True)
        return {"samples": len(self), "trajectories": len(self.trajectory_ids()),
                "samples_per_state": {CONTACT_STATES[s]: int(c) for s, c in zip(states, counts)}}

    def normalization(self, seed: int = 0) -> Normalization:
        """Statistics of the wrench window and the contact points of these windows."""
        n = len(self)
        rows = np.sort(np.random.default_rng(seed).choice(
            n, size=min(n, NORM_MAX_WINDOWS), replace=False))
        points = self.arrays["contact_points"][rows].reshape(-1, 3)
        points = points[np.isfinite(points).all(axis=1)]
        return Normalization.from_arrays(self.arrays["wrench"][rows], points)

    # --- per batch --------------------------------------------------------------------
    def global_features(self, idx: np.ndarray, norm: Normalization) -> np.ndarray:
        """(n, GLOBAL_FEATURE_DIM) float32 conditioning vectors of windows idx."""
        a = self.arrays
        return global_features(a["wrench"][idx], a["q"][idx], a["link_pos"][idx],
                               a["link_quat"][idx], norm)

    def link_poses(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Link positions (n, 7, 3) m and rotations (n, 7, 3, 3), base_link, float32."""
        return self.arrays["link_pos"][idx], quat_to_rotation(self.arrays["link_quat"][idx])

    def target_points(self, idx: np.ndarray, n_points: int, norm: Normalization) -> np.ndarray:
        """X^[0] (n, n_points, 3) normalised: r_1 everywhere, or r_1/r_2 alternating."""
        return norm.normalize_points(self.duplicated_contacts(idx, n_points)).astype(np.float32)

    def duplicated_contacts(self, idx: np.ndarray, n_points: int) -> np.ndarray:
        """Contact points (n, n_points, 3) m, base_link, duplicated as the targets are."""
        cp = self.arrays["contact_points"][idx]  # (n, 2, 3), NaN where n_c = 1
        dual = self.arrays["n_contacts"][idx] == 2
        which = np.arange(n_points) % 2  # 0, 1, 0, 1, ...
        pick = np.where(dual[:, None], which[None, :], 0)  # (n, P)
        return np.take_along_axis(cp, pick[..., None], axis=1)

    def first_contacts(self, idx: np.ndarray, norm: Normalization) -> np.ndarray:
        """r_{t,1} (n, 3) normalised (the historical result's source, Algorithm 1)."""
        return norm.normalize_points(self.arrays["contact_points"][idx][:, 0]).astype(np.float32)

    def dual_labels(self, idx: np.ndarray) -> np.ndarray:
        """(n,) int64: 0 single, 1 dual (trans_dual and steady_dual), the classifier's y."""
        return (self.arrays["state"][idx] != STATE_SINGLE).astype(np.int64)
