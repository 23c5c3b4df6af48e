"""Demonstration episodes in and out: robomimic / LIBERO HDF5, directories of them, and npz.

robomimic / LIBERO HDF5 layout (what ``tempovla generate`` writes)::

    data/                       attrs: env_args (JSON), language_instruction, layout, ...
      demo_0/                   attrs: num_samples
        actions   (T, D)
        states    (T, S)        simulator states, optional
        obs/<key> (T, ...)      observations, optional
        rewards, dones (T,)     optional

LIBERO's released files (``data`` with a ``problem_info`` attribute, ``obs/ee_pos`` ...) are recognised and read with
their attributes by :mod:`tempovla.data.libero_release`. LeRobot v3 dataset directories are read by
:func:`tempovla.data.lerobot.read_lerobot`.

npz: either one episode (``actions``, optional ``states``, ``obs/<key>``) or several (``<demo>/actions``, ...).
"""

from __future__ import annotations

import json
import os
import re
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from tempovla.common import atomic_path
from tempovla.data.episode import Episode
from tempovla.data.frame_cache import FrameCache, is_frames
from tempovla.data.libero_release import is_release_attrs, release_attrs

EPISODE_SUFFIXES = (".hdf5", ".h5", ".npz")


def _natural_key(name: str) -> list:
    return [int(tok) if tok.isdigit() else tok for tok in re.split(r"(\d+)", name)]


def _attr_value(v: Any) -> Any:
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


def read_episodes(
    path: str | os.PathLike, *, load_obs: bool = True, frame_cache: str | os.PathLike | None = None
) -> list[Episode]:
    """Read every episode of a robomimic/LIBERO HDF5 file, an npz file, a directory of such files, or a LeRobot v3
    dataset directory (one with ``meta/info.json``; see :mod:`tempovla.data.lerobot`, needs the ``lerobot`` extra).

    Args:
        path: the file or directory.
        load_obs: also read ``obs/*`` (images can be large; statistics need actions only).
        frame_cache: a directory: the camera frames of HDF5 files are decoded once into it and read memory-mapped
            (:mod:`tempovla.data.frame_cache`; npz and LeRobot datasets are read as without it).

    Raises:
        ValueError: one line naming the file and what is missing or malformed.
    """
    p = Path(path)
    if p.is_dir() and (p / "meta" / "info.json").is_file():
        from tempovla.data.lerobot import read_lerobot  # pyarrow only when a LeRobot dataset is read

        return read_lerobot(p, load_obs=load_obs)
    if p.is_dir():
        files = sorted(
            (f for f in p.iterdir() if f.suffix in EPISODE_SUFFIXES and not f.name.startswith(".")),
            key=lambda f: _natural_key(f.name),
        )
        if not files:
            raise ValueError(f"{p}: directory holds no {'/'.join(EPISODE_SUFFIXES)} episode files")
        out: list[Episode] = []
        for f in files:
            try:
                file_episodes = read_episodes(f, load_obs=load_obs, frame_cache=frame_cache)
            except EmptyEpisodeFile as exc:
                # a task that kept no demo leaves an empty file: the rest of the folder is still a dataset
                print(f"warning: skipping {exc}", file=sys.stderr)
                continue
            for ep in file_episodes:
                out.append(Episode(f"{f.stem}/{ep.name}", ep.actions, ep.obs, ep.states, ep.attrs, ep.extras))
        if not out:
            raise ValueError(f"{p}: no file of the directory holds a demonstration")
        return out
    if not p.exists():
        raise ValueError(f"{p}: no such file or directory")
    if p.suffix == ".npz":
        return _read_npz(p, load_obs)
    if p.suffix in (".hdf5", ".h5"):
        return _read_hdf5(p, load_obs, FrameCache(frame_cache, p) if frame_cache is not None else None)
    raise ValueError(f"{p}: unsupported file type {p.suffix!r}; expected one of {', '.join(EPISODE_SUFFIXES)}")


class EmptyEpisodeFile(ValueError):
    """An episode file with no demonstrations (``tempovla generate`` writes one for a task that kept nothing)."""


def _read_hdf5(path: Path, load_obs: bool, cache: FrameCache | None = None) -> list[Episode]:
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{path}: not a readable HDF5 file ({exc.__class__.__name__}: {exc})") from None
    with f:
        if "data" not in f:
            raise ValueError(f"{path}: missing group 'data' (expected robomimic layout data/demo_N/actions)")
        data = f["data"]
        file_attrs = {k: _attr_value(v) for k, v in data.attrs.items()}
        extra_keys: tuple[str, ...] = ("rewards", "dones", "delta_actions")  # delta_actions: tempovla targets
        if is_release_attrs(file_attrs):  # LIBERO's released layout (tempovla.data.libero_release)
            file_attrs = release_attrs(file_attrs, path)
            extra_keys += ("robot_states",)
        names = sorted(data.keys(), key=_natural_key)
        if not names:
            raise EmptyEpisodeFile(f"{path}: group 'data' holds no demonstrations")
        episodes = []
        for name in names:
            grp = data[name]
            if "actions" not in grp:
                raise ValueError(f"{path}: missing key 'data/{name}/actions'")
            try:
                actions = np.asarray(grp["actions"][()], dtype=np.float64)
                states = np.asarray(grp["states"][()]) if "states" in grp else None
                obs = {}
                if load_obs and "obs" in grp:
                    obs = _datasets(grp["obs"], cache=cache, where=f"{name}/obs/")
                extras = {k: np.asarray(grp[k][()]) for k in extra_keys if k in grp}
            except (OSError, KeyError) as exc:
                raise ValueError(f"{path}: data/{name} is truncated or corrupt ({exc})") from None
            attrs = {**file_attrs, **{k: _attr_value(v) for k, v in grp.attrs.items()}}
            _check_lengths(path, name, actions, states, obs)
            episodes.append(Episode(name, actions, obs, states, attrs, extras))
    return episodes


def _datasets(
    group: Any, prefix: str = "", *, cache: FrameCache | None = None, where: str = ""
) -> dict[str, np.ndarray]:
    """Every dataset under an HDF5 group, by its path below it (``view/agentview``: a key with a slash is a
    nested group in HDF5); with ``cache``, camera frames memory-mapped from it (``where``: the group's path in the
    file, naming the entries)."""
    out: dict[str, np.ndarray] = {}
    for key, item in group.items():
        if hasattr(item, "keys"):
            out.update(_datasets(item, f"{prefix}{key}/", cache=cache, where=where))
        elif cache is not None and is_frames(item):
            out[prefix + key] = cache.frames(item, where + prefix + key)
        else:
            out[prefix + key] = np.asarray(item[()])
    return out


def _read_npz(path: Path, load_obs: bool) -> list[Episode]:
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable npz file ({exc})") from None
    with z:
        keys = list(z.keys())
        if "actions" in keys:
            groups = {"": ""}
        else:
            groups = {k[: -len("/actions")]: k[: -len("actions")] for k in keys if k.endswith("/actions")}
            if not groups:
                raise ValueError(f"{path}: missing key 'actions' (or '<demo>/actions')")
        episodes = []
        for name in sorted(groups, key=_natural_key):
            prefix = groups[name]
            actions = np.asarray(z[prefix + "actions"], dtype=np.float64)
            states = np.asarray(z[prefix + "states"]) if prefix + "states" in keys else None
            obs = {}
            if load_obs:
                obs = {k[len(prefix) + 4 :]: np.asarray(z[k]) for k in keys if k.startswith(prefix + "obs/")}
            _check_lengths(path, name or "actions", actions, states, obs)
            episodes.append(Episode(name or path.stem, actions, obs, states, {}, {}))
    return episodes


def _check_lengths(path: Path, name: str, actions: np.ndarray, states, obs: dict) -> None:
    if actions.ndim != 2:
        raise ValueError(f"{path}: {name} actions must be (T, D), got shape {actions.shape}")
    t = len(actions)
    for key, arr in [("states", states), *((f"obs/{k}", v) for k, v in obs.items())]:
        if arr is not None and len(arr) != t:
            raise ValueError(f"{path}: {name} has {t} actions but {len(arr)} {key}")


def write_episodes(
    path: str | os.PathLike,
    episodes: Iterable[Episode],
    attrs: dict[str, Any] | None = None,
    *,
    compression: str | None = "gzip",
) -> Path:
    """Write episodes as a robomimic/LIBERO HDF5 file, atomically: a temporary name, then a rename.

    File-level ``attrs`` go on ``data``; dicts and lists are stored as JSON strings.
    """
    import h5py

    path = Path(path)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            data = f.create_group("data")
            total = 0
            for i, ep in enumerate(episodes):
                grp = data.create_group(ep.name if "/" not in ep.name else f"demo_{i}")
                grp.create_dataset("actions", data=ep.actions, compression=compression)
                if ep.states is not None:
                    grp.create_dataset("states", data=ep.states, compression=compression)
                for key, arr in ep.obs.items():
                    grp.create_dataset(f"obs/{key}", data=arr, compression=compression)
                for key, arr in ep.extras.items():
                    grp.create_dataset(key, data=arr, compression=compression)
                grp.attrs["num_samples"] = len(ep.actions)
                total += len(ep.actions)
            for key, value in (attrs or {}).items():
                data.attrs[key] = json.dumps(value) if isinstance(value, dict | list) else value
            data.attrs["total"] = total
    return path
