"""LeRobot v3 export and reading in the core install (pyarrow, no LeRobot): exact round trips, atomic writes, the
statistics LeRobot normalizes with, and the readers (``stats``, ``train``) taking an exported directory.

That LeRobot's own ``LeRobotDataset`` reloads an export with identical values is checked by the plugin's tests
(integrations/lerobot/tests/test_dataset.py), in its Python 3.12 venv.
"""

import json
import subprocess
import sys

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pytest.importorskip("PIL")

import pyarrow.parquet as pq  # noqa: E402

from tempovla.data import Episode, read_episodes, write_episodes  # noqa: E402
from tempovla.data import lerobot as lr  # noqa: E402


def episodes(n_eps=3, images=True, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_eps):
        t = 7 + 3 * i
        obs = {"state": rng.normal(size=(t, 5)).astype(np.float32), "eef_pos": rng.normal(size=(t, 3))}
        if images:
            obs["agentview_rgb"] = rng.integers(0, 256, size=(t, 6, 8, 3), dtype=np.uint8)
        attrs = {
            "language_instruction": f"task {i % 2}",
            "env_args": json.dumps({"env_kwargs": {"control_freq": 20, "suite": "libero_object", "task_index": i % 2}}),
            "suite": "libero_object",
            "task_index": i % 2,
            "layout": "libero",
        }
        out.append(Episode(f"demo_{i}", rng.normal(size=(t, 7)), obs, rng.normal(size=(t, 11)), attrs))
    return out


def test_export_then_read_is_exact_where_the_format_allows(tmp_path):
    eps = episodes()
    out = lr.export_lerobot(eps, tmp_path / "ds", "tempovla/test")
    assert lr.is_lerobot_dataset(out)
    back = read_episodes(out)  # read_episodes dispatches on meta/info.json
    assert [b.name for b in back] == [e.name for e in eps]
    for e, b in zip(eps, back, strict=True):
        np.testing.assert_array_equal(b.actions, e.actions.astype(np.float32))  # LeRobot stores float32
        np.testing.assert_array_equal(b.obs["state"], e.obs["state"])
        np.testing.assert_array_equal(b.obs["agentview_rgb"], e.obs["agentview_rgb"])  # PNG is lossless
        np.testing.assert_array_equal(b.states, e.states)  # float64: replay restores the exact initial state
        assert b.states.dtype == np.float64
        assert "eef_pos" not in b.obs  # only state and cameras are exported
        for key in ("language_instruction", "env_args", "suite", "task_index", "layout"):
            assert b.attrs[key] == e.attrs[key]
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, 7 + 10 + 13, 2)
    assert info["features"]["observation.images.agentview_rgb"]["shape"] == [6, 8, 3]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_indices_tasks_and_episode_table_are_consistent(tmp_path):
    eps = episodes(images=False)
    out = lr.export_lerobot(eps, tmp_path / "ds", "x")
    data = pq.read_table(out / "data/chunk-000/file-000.parquet").to_pydict()
    assert data["index"] == list(range(30))
    assert data["frame_index"][:7] == list(range(7)) and data["frame_index"][7] == 0
    np.testing.assert_allclose(data["timestamp"][:3], [0, 0.05, 0.1], rtol=1e-6)
    tasks = pq.read_table(out / "meta/tasks.parquet")
    assert tasks.to_pydict() == {"task_index": [0, 1], "task": ["task 0", "task 1"]}
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]  # LeRobot indexes by task
    epi = pq.read_table(out / lr.EPISODES_PATH).to_pydict()
    assert epi["dataset_from_index"] == [0, 7, 17] and epi["dataset_to_index"] == [7, 17, 30]
    assert epi["tasks"] == [["task 0"], ["task 1"], ["task 0"]] and data["task_index"][7] == 1


def test_stats_are_what_lerobot_normalizes_with(tmp_path):
    eps = episodes()
    out = lr.export_lerobot(eps, tmp_path / "ds", "x")
    stats = json.loads((out / "meta/stats.json").read_text())
    actions = np.concatenate([e.actions for e in eps]).astype(np.float32).astype(np.float64)
    a = stats["action"]
    np.testing.assert_allclose(a["mean"], actions.mean(0), atol=1e-12)
    np.testing.assert_allclose(a["std"], actions.std(0), atol=1e-12)  # exact merge of per-episode moments
    np.testing.assert_array_equal(a["min"], actions.min(0))
    np.testing.assert_array_equal(a["max"], actions.max(0))
    assert a["count"] == [30]
    assert set(a) == {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}  # pi0.5's quantiles
    assert np.all(np.asarray(a["q01"]) <= np.asarray(a["q99"]))
    img = np.asarray(stats["observation.images.agentview_rgb"]["mean"])
    assert img.shape == (3, 1, 1) and np.all((img > 0.3) & (img < 0.7))  # uniform random pixels, scaled to [0, 1]


def test_large_exports_split_into_several_data_files(tmp_path, monkeypatch):
    monkeypatch.setattr(lr, "DATA_FILE_SIZE_MB", 1e-4)  # ~100 bytes: every episode gets its own file
    eps = episodes(images=False)
    out = lr.export_lerobot(eps, tmp_path / "ds", "x")
    files = sorted((out / "data").glob("*/*.parquet"))
    assert [f.name for f in files] == ["file-000.parquet", "file-001.parquet", "file-002.parquet"]
    epi = pq.read_table(out / lr.EPISODES_PATH).to_pydict()
    assert epi["data/file_index"] == [0, 1, 2]
    back = read_episodes(out)
    for e, b in zip(eps, back, strict=True):
        np.testing.assert_array_equal(b.actions, e.actions.astype(np.float32))


def test_a_failed_export_leaves_nothing_behind(tmp_path, monkeypatch):
    calls = []

    def failing_png(frame):
        calls.append(1)
        if len(calls) > 10:
            raise OSError("disk full")
        return b"png"

    monkeypatch.setattr(lr, "_png", failing_png)
    with pytest.raises(OSError, match="disk full"):
        lr.export_lerobot(episodes(), tmp_path / "ds", "x")
    assert list(tmp_path.iterdir()) == []


def test_bad_input_is_a_one_line_error(tmp_path):
    eps = episodes(images=False)
    (tmp_path / "exists").mkdir()
    with pytest.raises(ValueError, match="already exists"):
        lr.export_lerobot(eps, tmp_path / "exists", "x")
    with pytest.raises(ValueError, match="bad repo id 'a b'"):
        lr.export_lerobot(eps, tmp_path / "d1", "a b")
    wide = Episode("wide", np.zeros((4, 8)), {"state": np.zeros((4, 5), np.float32)})
    with pytest.raises(ValueError, match="'wide' has actions of shape"):
        lr.export_lerobot([*eps, wide], tmp_path / "d2", "x")
    bare = Episode("bare", np.zeros((4, 7)), {}, None, {"env_args": eps[0].attrs["env_args"]})
    with pytest.raises(ValueError, match="'bare' has neither obs/state nor simulator states"):
        lr.export_lerobot([bare], tmp_path / "d3", "x")
    no_fps = Episode("n", np.zeros((4, 7)), {"state": np.zeros((4, 2), np.float32)})
    with pytest.raises(ValueError, match="pass --fps"):
        lr.export_lerobot([no_fps], tmp_path / "d4", "x")
    with pytest.raises(ValueError, match="camera obs/wrist"):
        lr.export_lerobot(eps, tmp_path / "d5", "x", image_keys=["wrist"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exists"]


def test_a_foreign_lerobot_dataset_reads_without_our_sidecar(tmp_path):
    out = lr.export_lerobot(episodes(), tmp_path / "ds", "x")
    (out / lr.SIDECAR).unlink()  # what a dataset written by LeRobot itself looks like
    back = read_episodes(out)
    assert [b.name for b in back] == ["episode_0", "episode_1", "episode_2"]
    assert [b.attrs["language_instruction"] for b in back] == ["task 0", "task 1", "task 0"]
    # LeRobot's own names stay (the ``lerobot`` observation naming), so eval can emit exactly them
    assert back[0].obs.keys() == {"observation.state", "observation.images.agentview_rgb"}
    assert back[0].obs["observation.images.agentview_rgb"].shape == (7, 6, 8, 3)
    assert {b.attrs["obs_names"] for b in back} == {"lerobot"}
    # statistics never decode images
    assert read_episodes(out, load_obs=False)[0].obs.keys() == {"observation.state"}


def test_another_codebase_version_is_refused(tmp_path):
    out = lr.export_lerobot(episodes(images=False), tmp_path / "ds", "x")
    info = json.loads((out / "meta/info.json").read_text())
    (out / "meta/info.json").write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    with pytest.raises(ValueError, match=r"codebase_version 'v2.1'.*convert_dataset_v21_to_v30"):
        read_episodes(out)


def _cli(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "tempovla.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def test_cli_export_then_stats_reads_the_lerobot_directory(tmp_path):
    src = tmp_path / "demos.hdf5"
    # float32-representable actions: LeRobot stores float32, so the statistics must then agree exactly
    eps = [
        Episode(e.name, e.actions.astype(np.float32).astype(np.float64), e.obs, e.states, e.attrs)
        for e in episodes(images=False)
    ]
    write_episodes(src, eps, {"language_instruction": "task 0", "env_args": eps[0].attrs["env_args"]})
    res = _cli("export", str(src), "--format", "lerobot", "--out", str(tmp_path / "ds"), "--repo-id", "t/x")
    assert res.returncode == 0, res.stderr
    assert "wrote 3 episodes, 30 frames, 1 tasks" in res.stdout
    on_hdf5 = json.loads(_cli("stats", str(src), "--json", "--speeds", "1,1.5").stdout)
    on_lerobot = json.loads(_cli("stats", str(tmp_path / "ds"), "--json", "--speeds", "1,1.5").stdout)
    on_hdf5.pop("path"), on_lerobot.pop("path")
    assert on_lerobot == on_hdf5
    again = _cli("export", str(src), "--out", str(tmp_path / "ds"), "--repo-id", "t/x")
    assert again.returncode == 2 and len(again.stderr.strip().splitlines()) == 1
    assert "already exists" in again.stderr


def test_train_reads_an_exported_directory(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("transformers")
    from tempovla.policy.synthetic import reach_episodes

    src = tmp_path / "reach.hdf5"
    write_episodes(src, reach_episodes(4, seed=1), compression=None)
    ds = tmp_path / "ds"
    assert _cli("export", str(src), "--out", str(ds), "--repo-id", "t/reach", "--fps", "20").returncode == 0
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "tempovla.policy.train", "--data", str(ds), "--preset", "tiny", "--steps", "2"]
    cmd += ["--batch-size", "4", "--out", str(run), "--log-every", "1", "--no-progress", "--threads", "1"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert len((run / "log.jsonl").read_text().splitlines()) == 2
