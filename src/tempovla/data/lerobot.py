"""LeRobot v3 datasets out of, and back into, tempovla episodes, without LeRobot itself.

People with GPUs train pi0.5 and SmolVLA through LeRobot, whose datasets are a directory in the "v3.0" layout::

    meta/info.json                                  codebase_version, fps, features (dtype, shape, names), counts
    meta/stats.json                                 per feature: min, max, mean, std, count, q01, q10, q50, q90, q99
    meta/tasks.parquet                              task_index, task (the language instruction)
    meta/episodes/chunk-000/file-000.parquet        per episode: length, tasks, where its rows are, its own stats
    data/chunk-CCC/file-FFF.parquet                 one row per frame: observation.*, action, indices, timestamp
    meta/tempovla.json                              ours, ignored by LeRobot: episode names and attributes

The core install (Python 3.11, no LeRobot: it needs Python 3.12 and a 5 GB torch stack) writes and reads this layout
with pyarrow alone (the ``lerobot`` extra), so that a dataset generated here trains in LeRobot and a LeRobot dataset
feeds ``tempovla stats``, ``replay`` and ``train``. The file layout was checked against what
``LeRobotDataset.create`` of lerobot 0.6.1 writes, and the plugin's tests reload our export with ``LeRobotDataset``.

What goes where: ``obs[state_key]`` (or the simulator states) -> ``observation.state`` float32; actions -> ``action``
float32 (LeRobot's convention; a float64 source is rounded); uint8 ``(T, H, W, 3)`` observations ->
``observation.images.<key>`` (PNG, LeRobot's ``image`` dtype, no video); simulator states -> ``sim_state`` float64
(exact, so ``replay`` restores the recorded initial state; policies ignore a key without the ``observation.`` prefix);
episode attributes (``env_args``, ``suite``, ``task_index``, ``layout``) -> ``meta/tempovla.json``. Other per-object
observation arrays and rewards/dones are not exported.
"""

from __future__ import annotations

import io
import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tempovla.common import atomic_path
from tempovla.data.episode import Episode

CODEBASE_VERSION = "v3.0"
#: Our sidecar file; bumped ``EXPORT_VERSION`` whenever its content changes meaning.
SIDECAR = "meta/tempovla.json"
EXPORT_VERSION = 1
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
CHUNKS_SIZE = 1000
DATA_FILE_SIZE_MB = 100
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
#: Image statistics look at this many evenly spaced frames per episode (LeRobot subsamples images too).
IMAGE_STATS_FRAMES = 100
DEFAULT_TASK = "perform the task"
#: The index columns of every frame, after the data columns, with their dtypes.
INDEX_COLUMNS = (
    ("timestamp", "float32"),
    ("frame_index", "int64"),
    ("episode_index", "int64"),
    ("index", "int64"),
    ("task_index", "int64"),
)
_REPO_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*(/[A-Za-z0-9][A-Za-z0-9._-]*)?$")


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ValueError("LeRobot datasets need pyarrow: pip install 'tempovla[lerobot]'") from None
    return pa, pq


def is_lerobot_dataset(path: str | os.PathLike) -> bool:
    """True when ``path`` is a directory with ``meta/info.json`` (a LeRobot dataset root)."""
    p = Path(path)
    return p.is_dir() and (p / "meta" / "info.json").is_file()


def _fps_of(attrs: dict[str, Any]) -> int | None:
    env_args = attrs.get("env_args")
    if isinstance(env_args, str):
        try:
            env_args = json.loads(env_args)
        except json.JSONDecodeError:
            env_args = None
    if isinstance(env_args, dict):
        freq = env_args.get("env_kwargs", {}).get("control_freq")
        if freq:
            return int(freq)
    return int(attrs["fps"]) if attrs.get("fps") else None


def _image_keys(episodes: Sequence[Any]) -> list[str]:
    """The uint8 ``(T, H, W, 3)`` observations every episode has (the cameras)."""
    keys = None
    for ep in episodes:
        found = {k for k, v in ep.obs.items() if v.dtype == np.uint8 and v.ndim == 4 and v.shape[-1] == 3}
        keys = found if keys is None else keys & found
    return sorted(keys or ())


def _stats(values: np.ndarray, axis: int | tuple[int, ...] = 0, keepdims: bool = False) -> dict[str, np.ndarray]:
    """LeRobot's per-feature statistics (population std, linear quantiles) as float64 arrays."""
    v = values.astype(np.float64, copy=False)
    out = {
        "min": v.min(axis=axis, keepdims=keepdims),
        "max": v.max(axis=axis, keepdims=keepdims),
        "mean": v.mean(axis=axis, keepdims=keepdims),
        "std": v.std(axis=axis, keepdims=keepdims),
    }
    for name, q in QUANTILES.items():
        out[name] = np.quantile(v, q, axis=axis, keepdims=keepdims)
    return out


def _image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel statistics of ``(N, H, W, 3)`` uint8 frames scaled to [0, 1], shaped ``(3, 1, 1)`` as LeRobot's."""
    chw = np.moveaxis(frames, -1, 0).reshape(frames.shape[-1], -1).astype(np.float64) / 255.0  # (3, N*H*W)
    return {k: v.reshape(-1, 1, 1) for k, v in _stats(chw, axis=1).items()}


def _merge_stats(parts: list[dict[str, np.ndarray]], counts: list[int]) -> dict[str, np.ndarray]:
    """Dataset statistics from per-episode ones: exact min, max, mean, std; count-weighted quantiles (as LeRobot)."""
    w = np.asarray(counts, dtype=np.float64)
    w = w / w.sum()
    mean = sum(wi * p["mean"] for wi, p in zip(w, parts, strict=True))
    var = sum(wi * (p["std"] ** 2 + (p["mean"] - mean) ** 2) for wi, p in zip(w, parts, strict=True))
    out = {
        "min": np.min([p["min"] for p in parts], axis=0),
        "max": np.max([p["max"] for p in parts], axis=0),
        "mean": mean,
        "std": np.sqrt(var),
    }
    for name in QUANTILES:
        out[name] = sum(wi * p[name] for wi, p in zip(w, parts, strict=True))
    return out


def _png(frame: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="PNG", compress_level=1)  # lossless either way; level 6 is 5x slower
    return buf.getvalue()


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, bytes):
        return value.decode()
    return value


def export_lerobot(
    episodes: Sequence[Any],
    out: str | os.PathLike,
    repo_id: str,
    *,
    fps: int | None = None,
    state_key: str = "state",
    image_keys: Sequence[str] | None = None,
    robot_type: str | None = None,
    source: str | None = None,
) -> Path:
    """Write episodes as a LeRobot v3 dataset directory, atomically (a hidden temporary directory, then a rename).

    Args:
        episodes: ``tempovla.data.Episode`` objects (read with ``load_obs=True`` to carry state and images).
        out: the dataset root to create; it must not exist (an existing dataset is never overwritten or merged).
        repo_id: the name LeRobot knows it by (``user/name``), stored in our sidecar; pass the same to
            ``LeRobotDataset(repo_id, root=out)``.
        fps: frames per second; default the episodes' ``env_args`` control frequency (LIBERO: 20).
        state_key: the observation holding the state vector (default ``state``); episodes without it use their
            simulator states.
        image_keys: camera observations to export; default every uint8 ``(T, H, W, 3)`` observation all episodes have.
        robot_type: LeRobot's ``robot_type`` field (default: none).
        source: where the episodes came from, recorded in the sidecar.

    Returns:
        ``out``.

    Raises:
        ValueError: one line naming the bad value: an existing ``out``, a malformed ``repo_id``, no episodes, differing
        action or state widths, a missing state or camera, an unknown fps, or pyarrow / Pillow not installed.
    """
    pa, pq = _pyarrow()
    out = Path(out)
    plan = _plan_export(episodes, out, repo_id, fps=fps, state_key=state_key, image_keys=image_keys)
    try:
        with atomic_path(out) as tmp:
            episode_rows, episode_stats, total = _write_data(pa, pq, tmp, episodes, plan)
            (tmp / "meta").mkdir(parents=True, exist_ok=True)
            _write_episodes_table(pa, pq, tmp, episode_rows, episode_stats)
            _write_tasks_table(pa, pq, tmp, plan.task_index)
            stats = _dataset_stats(episode_rows, episode_stats, total)
            _write_info(tmp, plan, len(episodes), total, robot_type, stats)
            sidecar = {
                "format": "tempovla.lerobot_export",
                "version": EXPORT_VERSION,
                "repo_id": repo_id,
                "source": source,
                "state_key": state_key,
                "image_keys": plan.image_features,
                "episodes": [
                    {"name": ep.name, "attrs": {k: _jsonable(v) for k, v in ep.attrs.items()}} for ep in episodes
                ],
            }
            (tmp / SIDECAR).write_text(json.dumps(sidecar, indent=1, default=str))
    except OSError as exc:
        # only the final move names ``out`` as its destination (a folder made there meanwhile): one line, not a trace
        if exc.filename2 is None or Path(exc.filename2) != out:
            raise
        raise ValueError(f"{out}: could not move the finished dataset into place ({exc})") from None
    return out


def _write_data(
    pa: Any, pq: Any, root: Path, episodes: Sequence[Any], plan: _ExportPlan
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], int]:
    """The data files; returns each episode's row of the episodes table, its statistics, and the frame count."""
    from tqdm import tqdm

    files = _DataFiles(root, pa, pq, _hf_metadata(plan.features))
    rows: list[dict[str, Any]] = []
    stats: list[dict[str, Any]] = []
    total = 0
    for i, ep in enumerate(tqdm(episodes, desc="export", unit="ep", disable=len(episodes) < 20)):
        table, episode_stats = _episode_table(pa, plan, i, ep, total)
        files.add(table)
        t = len(ep.actions)
        rows.append(
            {
                "episode_index": i,
                "tasks": [plan.tasks[i]],
                "length": t,
                "data/chunk_index": files.counter // CHUNKS_SIZE,
                "data/file_index": files.counter % CHUNKS_SIZE,
                "dataset_from_index": total,
                "dataset_to_index": total + t,
            }
        )
        stats.append(episode_stats)
        total += t
    files.flush()
    return rows, stats, total


@dataclass(frozen=True)
class _ExportPlan:
    """What an export writes, checked before anything is: the frame rate, the cameras, each episode's state and task,
    and the features of ``meta/info.json``."""

    fps: float  # as given (info.json records it as an int)
    keys: list[str]  # camera observations
    image_features: dict[str, str]  # observation.images.<key> -> key
    states: list[np.ndarray]  # per episode, (T, S) float32
    tasks: list[str]  # per episode
    task_index: dict[str, int]
    with_sim: bool  # every episode has simulator states of one width: exported as sim_state
    features: dict[str, dict[str, Any]]


def _plan_export(
    episodes: Sequence[Any],
    out: Path,
    repo_id: str,
    *,
    fps: int | None,
    state_key: str,
    image_keys: Sequence[str] | None,
) -> _ExportPlan:
    """Check the request and the episodes (one-line errors naming the bad value) and plan the export."""
    if not _REPO_ID.match(repo_id or ""):
        raise ValueError(f"bad repo id {repo_id!r}: expected 'name' or 'user/name' (letters, digits, . _ -)")
    if out.exists():
        raise ValueError(f"{out} already exists; remove it or choose another --out (datasets are never overwritten)")
    if not episodes:
        raise ValueError("no episodes to export")
    first = episodes[0]
    fps = fps if fps is not None else _fps_of(first.attrs)
    if not fps or fps <= 0:
        raise ValueError(f"unknown frame rate for {first.name!r} (no env_args control_freq): pass --fps")
    keys = _image_keys(episodes) if image_keys is None else list(image_keys)
    if keys:
        try:
            import PIL  # noqa: F401
        except ImportError:
            raise ValueError("exporting images needs Pillow: pip install 'tempovla[lerobot]'") from None
    action_dim = first.actions.shape[1]
    states_list, tasks, task_index = [], [], {}
    for ep in episodes:
        states_list.append(_export_state(ep, state_key, keys, action_dim, states_list[0] if states_list else None))
        task = str(ep.attrs.get("language_instruction") or DEFAULT_TASK)
        tasks.append(task)
        task_index.setdefault(task, len(task_index))
    sim_widths = {None if ep.states is None else ep.states.reshape(len(ep.states), -1).shape[1] for ep in episodes}
    with_sim = len(sim_widths) == 1 and None not in sim_widths
    image_features = {f"observation.images.{k}": k for k in keys}
    features = _features(
        first, states_list[0].shape[1], action_dim, image_features, sim_widths.pop() if with_sim else None
    )
    return _ExportPlan(fps, keys, image_features, states_list, tasks, task_index, with_sim, features)


def _export_state(
    ep: Any, state_key: str, keys: Sequence[str], action_dim: int, first: np.ndarray | None
) -> np.ndarray:
    """One episode's ``(T, S)`` float32 state, after checking its actions, state and cameras against the first's."""
    if ep.actions.ndim != 2 or ep.actions.shape[1] != action_dim:
        raise ValueError(
            f"episode {ep.name!r} has actions of shape {ep.actions.shape}, the first has width {action_dim}"
        )
    if state_key in ep.obs:
        state = np.asarray(ep.obs[state_key]).reshape(len(ep.actions), -1)
    elif ep.states is not None:
        state = np.asarray(ep.states).reshape(len(ep.actions), -1)
    else:
        raise ValueError(f"episode {ep.name!r} has neither obs/{state_key} nor simulator states (see --state-key)")
    if first is not None and state.shape[1] != first.shape[1]:
        raise ValueError(f"episode {ep.name!r} has state width {state.shape[1]}, the first has {first.shape[1]}")
    for key in keys:
        if key not in ep.obs:
            raise ValueError(f"episode {ep.name!r} has no camera obs/{key}")
    return state.astype(np.float32)


def _features(
    first: Any, state_dim: int, action_dim: int, image_features: dict[str, str], sim_width: int | None
) -> dict[str, dict[str, Any]]:
    """The ``features`` of ``meta/info.json``: dtype, shape and names of every column."""
    features: dict[str, dict[str, Any]] = {
        "observation.state": {"dtype": "float32", "shape": [state_dim], "names": None},
        "action": {"dtype": "float32", "shape": [action_dim], "names": None},
    }
    for lkey, key in image_features.items():
        h, w, c = first.obs[key].shape[1:]
        features[lkey] = {"dtype": "image", "shape": [h, w, c], "names": ["height", "width", "channels"]}
    if sim_width is not None:
        features["sim_state"] = {"dtype": "float64", "shape": [sim_width], "names": None}
    for key, dtype in INDEX_COLUMNS:
        features[key] = {"dtype": dtype, "shape": [1], "names": None}
    return features


def _hf_metadata(features: dict[str, dict[str, Any]]) -> dict[bytes, bytes]:
    """The Hugging Face ``datasets`` schema a data file carries in its parquet metadata (LeRobot reads it)."""
    hf_features = {}
    for key, ft in features.items():
        if ft["dtype"] == "image":
            hf_features[key] = {"_type": "Image"}
        elif ft["shape"] == [1]:
            hf_features[key] = {"dtype": ft["dtype"], "_type": "Value"}
        else:
            hf_features[key] = {
                "feature": {"dtype": ft["dtype"], "_type": "Value"},
                "length": ft["shape"][0],
                "_type": "List",
            }
    return {b"huggingface": json.dumps({"info": {"features": hf_features}}).encode()}


class _DataFiles:
    """``data/chunk-CCC/file-FFF.parquet``: episode tables gathered into files of about ``DATA_FILE_SIZE_MB``."""

    def __init__(self, root: Path, pa: Any, pq: Any, metadata: dict[bytes, bytes]) -> None:
        self.root, self.pa, self.pq, self.metadata = root, pa, pq, metadata
        self.pending: list[Any] = []
        self.pending_bytes = 0
        self.counter = 0  # the file the next table goes into

    def add(self, table: Any) -> None:
        if self.pending and self.pending_bytes + table.nbytes > DATA_FILE_SIZE_MB * 2**20:
            self.flush()
        self.pending.append(table)
        self.pending_bytes += table.nbytes

    def flush(self) -> None:
        if not self.pending:
            return
        table = self.pa.concat_tables(self.pending).replace_schema_metadata(self.metadata)
        path = self.root / DATA_PATH.format(
            chunk_index=self.counter // CHUNKS_SIZE, file_index=self.counter % CHUNKS_SIZE
        )
        path.parent.mkdir(parents=True, exist_ok=True)
        self.pq.write_table(table, path)
        self.pending, self.pending_bytes = [], 0
        self.counter += 1


def _episode_table(pa: Any, plan: _ExportPlan, i: int, ep: Any, first_index: int) -> tuple[Any, dict[str, Any]]:
    """Episode ``i``'s rows (one per frame) and its per-feature statistics."""
    t = len(ep.actions)
    frame = np.arange(t, dtype=np.int64)
    actions = np.asarray(ep.actions, dtype=np.float32)
    state = plan.states[i]
    columns: dict[str, Any] = {
        "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(state.ravel()), state.shape[1]),
        "action": pa.FixedSizeListArray.from_arrays(pa.array(actions.ravel()), actions.shape[1]),
    }
    stats = {"observation.state": _stats(state), "action": _stats(actions)}
    image_type = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    for lkey, key in plan.image_features.items():
        frames = np.asarray(ep.obs[key], dtype=np.uint8)
        columns[lkey] = pa.array([{"bytes": _png(f), "path": None} for f in frames], type=image_type)
        pick = np.unique(np.linspace(0, t - 1, min(t, IMAGE_STATS_FRAMES)).round().astype(int))
        stats[lkey] = _image_stats(frames[pick])
    if plan.with_sim:
        sim = np.asarray(ep.states, dtype=np.float64).reshape(t, -1)
        columns["sim_state"] = pa.FixedSizeListArray.from_arrays(pa.array(sim.ravel()), sim.shape[1])
        stats["sim_state"] = _stats(sim)
    index_cols = {
        "timestamp": (frame / plan.fps).astype(np.float32),
        "frame_index": frame,
        "episode_index": np.full(t, i, dtype=np.int64),
        "index": frame + first_index,
        "task_index": np.full(t, plan.task_index[plan.tasks[i]], dtype=np.int64),
    }
    for key, arr in index_cols.items():
        columns[key] = pa.array(arr)
        stats[key] = _stats(arr[:, None])
    return pa.table(columns), stats


def _dataset_stats(rows: list[dict[str, Any]], stats: list[dict[str, Any]], total: int) -> dict[str, Any]:
    """``meta/stats.json``: every feature's statistics over the whole dataset, merged from the episodes'."""
    lengths = [row["length"] for row in rows]
    out = {}
    for key in stats[0]:
        merged = _merge_stats([s[key] for s in stats], lengths)
        out[key] = {k: v.tolist() for k, v in merged.items()}
        out[key]["count"] = [total]
    return out


def _write_episodes_table(pa: Any, pq: Any, root: Path, rows: list[dict[str, Any]], stats: list[dict]) -> None:
    """``meta/episodes/chunk-000/file-000.parquet``: per episode its length, task, rows and statistics."""
    lengths = [row["length"] for row in rows]
    columns: dict[str, Any] = {k: [row[k] for row in rows] for k in rows[0]}
    columns["tasks"] = pa.array(columns["tasks"], type=pa.list_(pa.string()))
    for key in stats[0]:
        for name in ("min", "max", "mean", "std", "count", *QUANTILES):
            if name == "count":
                columns[f"stats/{key}/count"] = pa.array([[n] for n in lengths], type=pa.list_(pa.int64()))
            else:
                columns[f"stats/{key}/{name}"] = [s[key][name].tolist() for s in stats]
    columns["meta/episodes/chunk_index"] = [0] * len(rows)
    columns["meta/episodes/file_index"] = [0] * len(rows)
    (root / EPISODES_PATH).parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(columns), root / EPISODES_PATH)


def _write_tasks_table(pa: Any, pq: Any, root: Path, task_index: dict[str, int]) -> None:
    """``meta/tasks.parquet``. LeRobot reads it with pandas and expects the task string as the index: the file
    carries pandas' own metadata."""
    ordered = sorted(task_index, key=task_index.get)
    column = {"metadata": None}
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", **column},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", **column},
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
    }
    table = pa.table(
        {"task_index": pa.array(range(len(ordered)), type=pa.int64()), "task": pa.array(ordered, type=pa.string())}
    ).replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
    pq.write_table(table, root / "meta" / "tasks.parquet")


def _write_info(
    root: Path, plan: _ExportPlan, episodes: int, total: int, robot_type: str | None, stats: dict[str, Any]
) -> None:
    """``meta/info.json`` and ``meta/stats.json``."""
    info = {
        "codebase_version": CODEBASE_VERSION,
        "fps": int(plan.fps),
        "features": plan.features,
        "total_episodes": episodes,
        "total_frames": total,
        "total_tasks": len(plan.task_index),
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_SIZE_MB,
        "video_files_size_in_mb": 200,
        "data_path": DATA_PATH,
        "video_path": None,
        "robot_type": robot_type,
        "splits": {"train": f"0:{episodes}"},
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    (root / "meta" / "stats.json").write_text(json.dumps(stats, indent=4))


def read_lerobot(path: str | os.PathLike, *, load_obs: bool = True) -> list[Any]:
    """Read a LeRobot v3 dataset directory as ``tempovla.data.Episode`` objects.

    ``action`` becomes the actions, ``observation.state`` ``obs["state"]``, ``observation.images.<key>`` (PNG images)
    ``obs[<key>]`` as uint8 ``(T, H, W, 3)``, any other ``observation.<key>`` ``obs[<key>]``, ``sim_state`` the
    simulator states. The task string is the ``language_instruction`` attribute. A dataset written by
    :func:`export_lerobot` gets its episode names and attributes back from our sidecar; any other (LeRobot's own
    LIBERO datasets) keeps LeRobot's feature names as obs keys (``observation.state``, ``observation.images.image``)
    and is marked ``obs_names = "lerobot"``. Video features are not decoded here (that needs LeRobot's video stack):
    they are left out of ``obs`` and listed in the ``video_features`` attribute.

    Raises:
        ValueError: one line naming the file and the problem (another codebase version, a missing ``action``, ...).
    """
    _, pq = _pyarrow()
    root = Path(path)
    info = _read_info(root)
    features: dict[str, dict] = info.get("features", {})
    try:
        tasks_table = pq.read_table(root / "meta" / "tasks.parquet").to_pydict()
    except OSError as exc:
        raise ValueError(f"{root}/meta/tasks.parquet: not readable ({exc})") from None
    tasks = dict(zip(tasks_table["task_index"], tasks_table["task"], strict=True))
    sidecar = _read_sidecar(root)
    obs_keys = _obs_columns(features, sidecar, load_obs)
    columns = ["action", "episode_index", "frame_index", "task_index"]
    if "sim_state" in features:
        columns.append("sim_state")
    columns += list(obs_keys)
    cat = _read_data(pq, root, columns, features)
    return _split_episodes(cat, obs_keys, tasks, info, sidecar.get("episodes") or [])


def _read_info(root: Path) -> dict[str, Any]:
    """``meta/info.json`` of a v3 dataset with an ``action`` feature (anything else is a one-line error)."""
    try:
        info = json.loads((root / "meta" / "info.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{root}/meta/info.json: not a readable LeRobot info file ({exc})") from None
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise ValueError(
            f"{root}: LeRobot codebase_version {version!r}; tempovla reads v3.x "
            "(convert with lerobot's convert_dataset_v21_to_v30)"
        )
    if "action" not in info.get("features", {}):
        raise ValueError(f"{root}: feature 'action' missing from meta/info.json")
    return info


def _read_sidecar(root: Path) -> dict[str, Any]:
    """Our ``meta/tempovla.json`` (episode names and attributes), or ``{}`` for a dataset not exported by us."""
    if not (root / SIDECAR).is_file():
        return {}
    sidecar = json.loads((root / SIDECAR).read_text())
    if sidecar.get("version") != EXPORT_VERSION:
        raise ValueError(f"{root}/{SIDECAR}: version {sidecar.get('version')!r}, this tempovla reads {EXPORT_VERSION}")
    return sidecar


def _obs_columns(features: dict[str, dict], sidecar: dict[str, Any], load_obs: bool) -> dict[str, str]:
    """``{observation.<...> column: obs key}`` to read (videos are not decoded; without ``load_obs`` the state only).

    Our own export gets its keys back from the sidecar; a dataset made by someone else keeps LeRobot's names
    (``observation.state``, ``observation.images.image``: the ``lerobot`` naming of :mod:`tempovla.data.obs_names`),
    so a policy trained on it reads what the simulator emits under ``--obs-names lerobot``."""
    image_names = sidecar.get("image_keys") or {}
    obs_keys: dict[str, str] = {}
    for key, ft in features.items():
        if not key.startswith("observation."):
            continue
        if not sidecar:
            name = key
        elif key == "observation.state":
            name = sidecar.get("state_key") or "state"
        elif key.startswith("observation.images."):
            name = image_names.get(key, key[len("observation.images.") :])
        else:
            name = key[len("observation.") :]
        if ft["dtype"] == "video" or (not load_obs and key != "observation.state"):
            continue
        obs_keys[key] = name
    return obs_keys


def _read_data(pq: Any, root: Path, columns: list[str], features: dict[str, dict]) -> dict[str, np.ndarray]:
    """Every data file's ``columns``, concatenated in file order (images decoded)."""
    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise ValueError(f"{root}: no data/*/*.parquet files")
    arrays: dict[str, list[np.ndarray]] = {c: [] for c in columns}
    for f in files:
        try:
            table = pq.read_table(f, columns=columns)
        except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a bad file
            raise ValueError(f"{f}: not a readable LeRobot data file ({exc.__class__.__name__}: {exc})") from None
        for c in columns:
            col = table.column(c)
            if features.get(c, {}).get("dtype") == "image":
                arrays[c].append(np.stack([_decode_image(v, root) for v in col.to_pylist()]))
            else:
                arrays[c].append(_column_numpy(col))
    return {c: np.concatenate(v) if v else np.empty(0) for c, v in arrays.items()}


def _split_episodes(
    cat: dict[str, np.ndarray],
    obs_keys: dict[str, str],
    tasks: dict[int, str],
    info: dict[str, Any],
    episodes_meta: list[dict[str, Any]],
) -> list[Any]:
    """The frames of the whole dataset as episodes, each in frame order, with its name and attributes."""
    episode_of = cat["episode_index"]
    order = np.lexsort((cat["frame_index"], episode_of))
    out = []
    for e in np.unique(episode_of):
        rows = order[episode_of[order] == e]
        task = tasks.get(int(cat["task_index"][rows[0]]), DEFAULT_TASK)
        if len(episodes_meta) == int(info.get("total_episodes", -1)) and int(e) < len(episodes_meta):
            name = episodes_meta[int(e)]["name"]
            attrs = dict(episodes_meta[int(e)]["attrs"])
        else:
            name, attrs = f"episode_{int(e)}", {}
        attrs.setdefault("language_instruction", task)
        attrs["fps"] = info.get("fps")
        if not episodes_meta:
            attrs["obs_names"] = "lerobot"
        videos = [k for k, ft in info.get("features", {}).items() if ft.get("dtype") == "video"]
        if videos:  # left out of obs: a policy asking for one is told why (tempovla.policy.dataset)
            attrs["video_features"] = videos
        actions = np.asarray(cat["action"][rows], dtype=np.float64).reshape(len(rows), -1)
        obs = {name_: np.asarray(cat[key][rows]) for key, name_ in obs_keys.items()}
        states = np.asarray(cat["sim_state"][rows], dtype=np.float64) if "sim_state" in cat else None
        out.append(Episode(name, actions, obs, states, attrs, {}))
    return out


def _column_numpy(col: Any) -> np.ndarray:
    """A pyarrow column as ``(N,)`` or, for a (fixed-size) list column, ``(N, width)`` numpy."""
    arr = col.combine_chunks()
    if hasattr(arr, "flatten") and hasattr(arr.type, "value_type"):
        flat = arr.flatten().to_numpy(zero_copy_only=False)
        return flat.reshape(len(arr), -1) if len(arr) else flat.reshape(0, 0)
    return arr.to_numpy(zero_copy_only=False)


def _decode_image(value: dict[str, Any] | None, root: Path) -> np.ndarray:
    from PIL import Image

    if not value:
        raise ValueError(f"{root}: an image cell is empty")
    if value.get("bytes") is not None:
        return np.asarray(Image.open(io.BytesIO(value["bytes"])).convert("RGB"))
    return np.asarray(Image.open(root / value["path"]).convert("RGB"))
