"""Where a run's stored histories live: in memory (the default) or in files on disk.

The :class:`~.assemble.Recorder` keeps its histories in *blocks* (a vehicle's recorded
outputs, a group of girder channels: channels x kept samples) and talks to one of two
stores through the same calls (``block`` to declare one, ``start``, ``put`` samples,
``close``, ``read`` a block, ``finish`` the result):

* :class:`MemoryStore`: one zero array per block (the default; what a run always did);
* :class:`DiskStore`: one ``.npy`` file per block, preallocated with its header
  (``numpy.lib.format``) under a temporary name; each batch of samples is written with
  ``os.pwrite``, one contiguous segment per channel, so the written data sits in the
  operating system's file cache and not in the process (a writable memory map would count
  its dirty pages in the process's resident memory).  ``close`` syncs the files and renames
  them into place; ``read`` maps them read-only (``np.load(..., mmap_mode="r")``).  A
  run that fails leaves its temporary files, which the next run into the folder removes
  (:func:`~.output.check_output_dir`).

A streamed folder also holds the *index* :data:`INDEX` (every channel in the result's
order: its file and row, or the small archive :data:`META` for the channels computed at
the end: positions and the quasi-static reference) and that archive (time axis, those
channels, the metadata).  :func:`open_histories` reads a folder back, checking every
file's size and header against the index first.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .atomic import atomic_write

__all__ = ["BATCH", "MemoryStore", "DiskStore", "open_histories", "HistoryError", "INDEX", "META", "INDEX_SCHEMA",
           "stream_files"]

INDEX = "history-index.json"
META = "result-meta.npz"
INDEX_SCHEMA = "maglev_ctrl.histories/1"
DTYPE = np.dtype("<f8")
# steps of a recorded stream gathered before its extremes, magnet summaries, girder
# channels and stored samples are computed and kept (or written)
BATCH = 1024


class HistoryError(ValueError):
    """A streamed folder that cannot be read (the message names the file and why)."""


class MemoryStore:
    """The histories in memory: one zero array (channels x samples) per block."""

    streamed = False

    def block(self, name: str, channels: list[str], n_keep: int) -> np.ndarray:  # noqa: ARG002
        return np.zeros((len(channels), n_keep))

    @staticmethod
    def put(block: np.ndarray, idx: slice, values: np.ndarray) -> None:
        """Samples ``idx`` of every channel of the block."""
        block[:, idx] = values

    def start(self) -> None:
        """Nothing to do: the blocks are allocated."""

    def close(self, n_kept: int, complete: bool) -> None:
        """Nothing to do: the arrays are the histories."""

    @staticmethod
    def finish(result):
        """The result as it is (a store on disk also writes the rest of the result)."""
        return result

    @staticmethod
    def read(block: np.ndarray) -> np.ndarray:
        return block


def _header(shape: tuple[int, int]) -> bytes:
    """The ``.npy`` header of a C-ordered float64 array of ``shape``."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": np.lib.format.dtype_to_descr(DTYPE),
                                               "fortran_order": False, "shape": tuple(shape)})
    return buf.getvalue()


def _pwrite_all(fd: int, data: memoryview, offset: int) -> None:
    while len(data):
        n = os.pwrite(fd, data, offset)
        if n <= 0:
            raise OSError(f"short write ({len(data)} bytes left); the disk may be full")
        data, offset = data[n:], offset + n


class _FileBlock:
    """One block's file while it is written: its descriptor, header length and shape."""

    def __init__(self, folder: Path, file: str, channels: list[str], n_keep: int):
        self.file, self.channels, self.shape = file, list(channels), (len(channels), n_keep)
        self.tmp = folder / f".{file}.stream.part"
        self.head = _header(self.shape)
        self.offset, self.row_bytes = len(self.head), n_keep * DTYPE.itemsize
        self.nbytes = self.offset + self.shape[0] * self.row_bytes
        self.fd = -1

    def open(self) -> None:
        """Create the temporary file (mode 0o666 less the umask, as for any new file): its
        header, then zeros to its full size (a sparse file: the samples not yet written read
        as zeros)."""
        self.fd = os.open(self.tmp, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o666)
        _pwrite_all(self.fd, memoryview(self.head), 0)
        os.ftruncate(self.fd, self.nbytes)

    def close_fd(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def __del__(self):  # a run that failed: its descriptor is not left open
        with contextlib.suppress(OSError):
            self.close_fd()

    def put(self, idx: slice, values: np.ndarray) -> None:
        if values.shape[1] == 0:
            return
        data = np.ascontiguousarray(values, dtype=DTYPE)
        start = self.offset + idx.start * DTYPE.itemsize
        for r in range(self.shape[0]):
            _pwrite_all(self.fd, memoryview(data[r]).cast("B"), start + r * self.row_bytes)


class DiskStore(MemoryStore):
    """The histories in ``.npy`` files of ``folder`` (see the module text); a block of no
    channels stays in memory."""

    streamed = True

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.blocks: list[_FileBlock] = []
        self.rows: dict[str, tuple[str, int]] = {}  # channel -> (file, row)
        self.n_kept, self.complete, self._closed = 0, False, False

    def block(self, name: str, channels: list[str], n_keep: int):
        if not channels or n_keep == 0:
            return super().block(name, channels, n_keep)
        b = _FileBlock(self.folder, f"history-{name}.npy", channels, n_keep)
        self.blocks.append(b)
        self.rows.update({c: (b.file, r) for r, c in enumerate(channels)})
        return b

    @staticmethod
    def put(block, idx: slice, values: np.ndarray) -> None:
        if isinstance(block, np.ndarray):
            block[:, idx] = values
        else:
            block.put(idx, values)

    def start(self) -> None:
        """Create every block's file (after the blocks are declared: the folder's manifest
        can list them all before any is made)."""
        for b in self.blocks:
            b.open()

    @property
    def files(self) -> list[str]:
        """The block files (final names), in the order they were made."""
        return [b.file for b in self.blocks]

    def close(self, n_kept: int, complete: bool) -> None:
        """Sync every file and rename it into place (the first ``n_kept`` samples of every
        channel are the run's; an interrupted run keeps the rest of the file zero)."""
        self.n_kept, self.complete = n_kept, complete
        if self._closed:
            return
        for b in self.blocks:
            os.fsync(b.fd)
            b.close_fd()
            os.replace(b.tmp, self.folder / b.file)
        self._closed = True

    def read(self, block) -> np.ndarray:
        if isinstance(block, np.ndarray):
            return block
        return np.load(self.folder / block.file, mmap_mode="r")

    def write_index(self, time: np.ndarray, channels: Mapping[str, np.ndarray], metadata: Mapping[str, Any],
                    timing: Mapping[str, float]) -> list[str]:
        """Write the small archive :data:`META` (the time axis, the channels not in a block
        file, the metadata) and the index :data:`INDEX`; returns the files the folder holds."""
        order = [[name, *self.rows[name]] if name in self.rows else [name, META, None] for name in channels]
        small = {f"ch:{name}": np.asarray(v) for name, v in channels.items() if name not in self.rows}
        with atomic_write(self.folder / META, "wb") as fh:
            np.savez(fh, time=time, metadata=json.dumps({**metadata, "timing": dict(timing)}, default=_plain), **small)
        index = {"schema": INDEX_SCHEMA, "n_samples": int(self.n_kept), "complete": bool(self.complete),
                 "files": {b.file: {"shape": list(b.shape), "dtype": DTYPE.str, "bytes": b.nbytes}
                           for b in self.blocks},
                 "channels": order}
        with atomic_write(self.folder / INDEX, "w") as fh:
            json.dump(index, fh, indent=1)
        return stream_files(self.files)


def stream_files(block_files: list[str]) -> list[str]:
    """Every file a streamed run writes besides ``summary.json``: its block files, the
    small archive and the index."""
    return list(block_files) + [META, INDEX]


def _plain(v: Any) -> Any:
    """NumPy scalars and arrays as Python values for JSON (non-finite floats stay NaN/inf,
    so that a summary reads back exactly)."""
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"{type(v).__name__} is not JSON serialisable")


def _check_block(folder: Path, file: str, spec: Mapping[str, Any]) -> None:
    """The file exists with the size and the ``.npy`` header the index gives."""
    path = folder / file
    if not path.is_file():
        raise HistoryError(f"{path}: missing; the index {INDEX} lists it (the folder is incomplete)")
    size = path.stat().st_size
    if size != spec["bytes"]:
        raise HistoryError(f"{path}: {size} bytes, expected {spec['bytes']} (shape {tuple(spec['shape'])} float64 "
                           f"and its header): the file is damaged or truncated")
    try:
        with open(path, "rb") as fh:
            version = np.lib.format.read_magic(fh)
            read = {(1, 0): np.lib.format.read_array_header_1_0,
                    (2, 0): np.lib.format.read_array_header_2_0}.get(version)
            if read is None:
                raise ValueError(f"format version {version}")
            shape, fortran, dtype = read(fh)
    except (ValueError, OSError, SyntaxError) as exc:
        raise HistoryError(f"{path}: not a NumPy .npy file ({exc}); the file is damaged") from None
    if list(shape) != list(spec["shape"]) or fortran or dtype.str != spec["dtype"]:
        raise HistoryError(f"{path}: header says shape {shape} {dtype.str}, the index {INDEX} shape "
                           f"{tuple(spec['shape'])} {spec['dtype']}: the file is damaged or from another run")


def open_histories(folder: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, Any]]:
    """``(time, channels, metadata)`` of a streamed folder, every block channel a read-only
    memory map (a row of its file); raises :class:`HistoryError` with one line naming the
    file for a missing, truncated or foreign file."""
    d = Path(folder)
    try:
        index = json.loads((d / INDEX).read_text())
        files, order, n = index["files"], index["channels"], int(index["n_samples"])
        if index.get("schema") != INDEX_SCHEMA:
            raise KeyError("schema")
    except FileNotFoundError:
        raise HistoryError(f"{d / INDEX}: missing; expected a folder written by a streamed run") from None
    except (OSError, ValueError, KeyError, TypeError):
        raise HistoryError(f"{d / INDEX}: damaged index; expected the JSON file a streamed run writes") from None
    for file, spec in files.items():
        _check_block(d, file, spec)
    maps = {file: np.load(d / file, mmap_mode="r") for file in files}
    try:
        with np.load(d / META, allow_pickle=False) as z:
            time, meta = z["time"], json.loads(str(z["metadata"]))
            small = {k[3:]: z[k] for k in z.files if k.startswith("ch:")}
    except (OSError, ValueError, KeyError) as exc:
        raise HistoryError(f"{d / META}: missing or damaged ({exc}); expected the archive a streamed run "
                           f"writes") from None
    if len(time) != n:
        raise HistoryError(f"{d / META}: {len(time)} time samples, the index {INDEX} says {n}: the folder mixes "
                           f"two runs")
    channels = {}
    for name, file, row in order:
        if file == META:
            channels[name] = small[name]
        elif file not in maps or not 0 <= int(row) < maps[file].shape[0]:
            raise HistoryError(f"{d / INDEX}: channel {name!r} points to {file} row {row}, which the folder does not "
                               f"hold: the index is damaged")
        else:
            channels[name] = maps[file][int(row), :n]
    return time, channels, meta
