"""Camera frames decoded once into uncompressed ``.npy`` files and read back memory-mapped.

A camera dataset is stored gzip-compressed, one chunk a frame (``tempovla generate --images``), so reading it
decodes every frame into the process's own memory: 5.9 GB for libero_object's 200 demos with two 128x128 cameras,
held by each training that reads them. Through a :class:`FrameCache` the frames are decoded once into
``<root>/<file>-<digest>/<demo>%2F<key>.npy`` and mapped read-only: the pages belong to the operating system's file
cache, so two trainings of the same data share one copy, and memory that runs short is given back to the cache
instead of killing a process. Batches are the same bytes as without the cache.

The digest covers the source file's resolved path, size and modification time: a regenerated file gets a fresh
entry (an old one is left for the user to delete). Each ``.npy`` is written under a temporary name and renamed, so a
killed writer leaves no half-written entry; processes that fill one cache at once take turns, so two trainings
started together decode each frame once.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

#: Frames decoded per read while an entry is written: bounds the memory a first read needs (about 6 MB at 128x128).
DECODE_BLOCK = 128


def is_frames(dataset: Any) -> bool:
    """A dataset of camera frames: ``(T, H, W, C)`` uint8 (what the cache holds; every other dataset is read as is)."""
    return len(dataset.shape) == 4 and dataset.dtype == np.uint8


class FrameCache:
    """Memory-mapped frames of one source file's camera datasets, below ``root``.

    Args:
        root: the cache directory (created when missing); a path that exists and is not a directory is a
            one-line ``ValueError``.
        source: the HDF5 file the frames come from.
    """

    def __init__(self, root: str | os.PathLike, source: str | os.PathLike):
        root, source = Path(root), Path(source)
        if root.exists() and not root.is_dir():
            raise ValueError(f"frame cache {root}: exists and is not a directory")
        stat = source.stat()
        key = f"{source.resolve()}\0{stat.st_size}\0{stat.st_mtime_ns}".encode()
        self.dir = root / f"{source.stem[:48]}-{hashlib.blake2b(key, digest_size=8).hexdigest()}"

    def path(self, name: str) -> Path:
        """The entry of dataset ``name`` (``demo_0/obs/agentview_rgb``: slashes quoted, one file a dataset)."""
        return self.dir / f"{quote(name, safe='')}.npy"

    def frames(self, dataset: Any, name: str) -> np.ndarray:
        """``dataset`` (an h5py dataset of frames, :func:`is_frames`) as a read-only memory map, decoded into its entry
        first when the entry is missing or does not match the dataset's shape. Processes filling one cache at once
        take turns (a lock file in the entry's folder), so each frame is decoded once."""
        shape = tuple(dataset.shape)
        if not shape[0]:
            return np.asarray(dataset[()])  # nothing to map (an empty file cannot be)
        path = self.path(name)
        cached = self._mapped(path, shape)
        if cached is not None:
            return cached
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            lock = open(self.dir / ".lock", "a")  # held across the write below
        except OSError as exc:
            raise ValueError(f"frame cache {self.dir}: cannot create it ({exc.strerror or exc})") from None
        with lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
            cached = self._mapped(path, shape)  # another process may have written it while this one waited
            if cached is None:
                self._write(dataset, path, shape)
                cached = self._mapped(path, shape)
        return cached

    @staticmethod
    def _mapped(path: Path, shape: tuple[int, ...]) -> np.ndarray | None:
        if not path.is_file():
            return None
        cached = np.load(path, mmap_mode="r")
        return cached if cached.shape == shape and cached.dtype == np.uint8 else None

    def _write(self, dataset: Any, path: Path, shape: tuple[int, ...]) -> None:
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        try:
            out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=shape)
            for start in range(0, shape[0], DECODE_BLOCK):
                stop = min(start + DECODE_BLOCK, shape[0])
                out[start:stop] = dataset[start:stop]
            out.flush()
            del out
            os.replace(tmp, path)
        except OSError as exc:  # a full disk, a read-only directory: the cache's fault, not the data's
            raise ValueError(f"frame cache {self.dir}: cannot write {path.name} ({exc.strerror or exc})") from None
        finally:
            tmp.unlink(missing_ok=True)
