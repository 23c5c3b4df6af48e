"""Camera frames decoded once into uncompressed ``.npy`` files and read back memory-mapped.

A camera dataset is stored gzip-compressed, one chunk a frame (``tempovla generate --images``), so reading it
decodes every frame into the process's own memory: 5.9 GB for libero_object's 200 demos with two 128x128 cameras,
held by each training that reads them. Through a :class:`FrameCache` the frames are decoded once into
``<root>/<file>-<digest>/<demo>%2F<key>.npy`` and mapped read-only: the pages belong to the operating system's file
cache, so two trainings of the same data share one copy, and memory that runs short is given back to the cache
instead of killing a process. Batches are the same bytes as without the cache.

The digest covers the source file's resolved path, size and modification time: a regenerated file gets a fresh
entry (an old one is left for the user to delete). Each ``.npy`` is written under a temporary name and renamed, so a
killed writer leaves no half-written entry, and two processes filling the same entry at once both end up reading a
complete one.
"""

from __future__ import annotations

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
        first when the entry is missing or does not match the dataset's shape."""
        path = self.path(name)
        shape = tuple(dataset.shape)
        if not shape[0]:
            return np.asarray(dataset[()])  # nothing to map (an empty file cannot be)
        if path.is_file():
            cached = np.load(path, mmap_mode="r")
            if cached.shape == shape and cached.dtype == np.uint8:
                return cached
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"frame cache {self.dir}: cannot create it ({exc.strerror or exc})") from None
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
        return np.load(path, mmap_mode="r")
