"""The frame cache: camera frames decoded once, read back memory-mapped, the same bytes as a plain read."""

from __future__ import annotations

import multiprocessing
import os
import time

import numpy as np
import pytest

from tempovla.data import frame_cache as fc
from tempovla.data.episodes import read_episodes, write_episodes
from tempovla.policy.synthetic import reach_episodes


@pytest.fixture()
def camera_file(tmp_path):
    episodes = reach_episodes(3, seed=1, image_size=16)
    for ep in episodes:
        ep.obs["view/wrist"] = np.ascontiguousarray(ep.obs["agentview_rgb"][:, ::-1])  # a nested group too
    return write_episodes(tmp_path / "cams.hdf5", episodes)  # gzip, as tempovla generate writes


def test_cached_frames_are_the_same_bytes_memory_mapped_and_the_rest_as_read(camera_file, tmp_path, monkeypatch):
    monkeypatch.setattr(fc, "DECODE_BLOCK", 7)  # several blocks a dataset: the block edges are exercised
    plain = read_episodes(camera_file)
    cached = read_episodes(camera_file, frame_cache=tmp_path / "cache")
    assert [e.name for e in cached] == [e.name for e in plain]
    for a, b in zip(plain, cached, strict=True):
        assert set(a.obs) == set(b.obs) == {"state", "agentview_rgb", "view/wrist"}
        for key in ("agentview_rgb", "view/wrist"):
            assert isinstance(b.obs[key], np.memmap) and not b.obs[key].flags.writeable
            assert b.obs[key].dtype == np.uint8 and np.array_equal(a.obs[key], b.obs[key])
        assert not isinstance(b.obs["state"], np.memmap) and np.array_equal(a.obs["state"], b.obs["state"])
        assert np.array_equal(a.actions, b.actions)
    (entry,) = (tmp_path / "cache").iterdir()
    assert entry.name.startswith("cams-")
    assert sorted(p.name for p in entry.glob("*.npy")) == sorted(
        f"demo_{i}%2Fobs%2F{k}.npy" for i in range(3) for k in ("agentview_rgb", "view%2Fwrist")
    )


def test_a_second_read_maps_the_entries_and_a_rewritten_file_gets_a_fresh_one(camera_file, tmp_path):
    cache = tmp_path / "cache"
    read_episodes(camera_file, frame_cache=cache)
    (entry,) = cache.iterdir()
    written = {p.name: p.stat().st_mtime_ns for p in entry.iterdir()}
    read_episodes(camera_file.parent, frame_cache=cache)  # the folder: the same file, the same entry
    assert {p.name: p.stat().st_mtime_ns for p in entry.iterdir()} == written
    episodes = reach_episodes(2, seed=5, image_size=16)
    write_episodes(camera_file, episodes)
    os.utime(camera_file, ns=(1, 1))  # a different time even on a coarse clock
    fresh = read_episodes(camera_file, frame_cache=cache)
    assert len(list(cache.iterdir())) == 2
    assert np.array_equal(fresh[1].obs["agentview_rgb"], episodes[1].obs["agentview_rgb"])


def test_an_entry_of_the_wrong_shape_is_rewritten_and_no_temporary_file_is_left(camera_file, tmp_path):
    cache = tmp_path / "cache"
    plain = read_episodes(camera_file)
    entry = fc.FrameCache(cache, camera_file).path("demo_0/obs/agentview_rgb")
    entry.parent.mkdir(parents=True)
    np.save(entry, np.zeros((2, 4, 4, 3), np.uint8))
    cached = read_episodes(camera_file, frame_cache=cache)
    assert np.array_equal(cached[0].obs["agentview_rgb"], plain[0].obs["agentview_rgb"])
    assert not [p for p in entry.parent.iterdir() if p.suffix == ".tmp"]


def _read_after(barrier, path, cache):
    barrier.wait()
    read_episodes(path, frame_cache=cache)


def test_processes_filling_one_cache_at_once_decode_each_dataset_once(camera_file, tmp_path, monkeypatch):
    record = tmp_path / "writes.txt"
    write = fc.FrameCache._write

    def counted(self, dataset, path, shape):
        with open(record, "a") as f:
            f.write(path.name + "\n")
        time.sleep(0.05)  # a slow decode: the window in which another reader finds the entry missing
        write(self, dataset, path, shape)

    monkeypatch.setattr(fc.FrameCache, "_write", counted)  # inherited by the forked readers
    ctx = multiprocessing.get_context("fork")
    barrier = ctx.Barrier(3)
    procs = [ctx.Process(target=_read_after, args=(barrier, camera_file, tmp_path / "cache")) for _ in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0, 0, 0]
    writes = record.read_text().split()
    assert len(writes) == len(set(writes)) == 6  # 3 demos x 2 cameras, each decoded by one reader only
    plain, cached = read_episodes(camera_file), read_episodes(camera_file, frame_cache=tmp_path / "cache")
    for a, b in zip(plain, cached, strict=True):
        assert np.array_equal(a.obs["view/wrist"], b.obs["view/wrist"])


def test_a_cache_path_that_is_a_file_is_a_one_line_error(camera_file, tmp_path):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("x")
    with pytest.raises(ValueError, match=r"^frame cache .*not_a_dir: exists and is not a directory$"):
        read_episodes(camera_file, frame_cache=blocker)


def test_a_training_batch_is_the_same_with_the_cache(camera_file, tmp_path):
    pytest.importorskip("torch")
    from tempovla.policy.dataset import VSTADataset, prepare_demos
    from tempovla.retime import ActionLayout

    layout = ActionLayout.preset("libero")
    items = []
    for cache in (None, tmp_path / "cache"):
        demos = prepare_demos(read_episodes(camera_file, frame_cache=cache), layout, image_keys=("agentview_rgb",))
        ds = VSTADataset(demos, (0.5, 1.0, 1.5), layout, 8, seed=3)
        items.append([ds[i] for i in range(6)])
    for a, b in zip(*items, strict=True):
        assert set(a) == set(b)
        for key in a:
            assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), key
