import h5py
import numpy as np
import pytest

from tempovla.data import Episode, bundled_path, read_episodes, write_episodes


def test_bundled_real_demos_read():
    eps = read_episodes(bundled_path("handover"))
    assert len(eps) == 7 and all(ep.actions.shape[1] == 14 for ep in eps)
    assert eps[0].states is not None and len(eps[0].states) == len(eps[0].actions)
    assert eps[0].attrs["layout"] == "bimanual_eef"


def test_hdf5_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    eps = [
        Episode(
            f"demo_{i}",
            rng.normal(size=(n, 7)),
            {"state": rng.normal(size=(n, 9)).astype(np.float32)},
            rng.normal(size=(n, 4)),
            {},
            {"rewards": np.zeros(n)},
        )
        for i, n in enumerate([5, 12])
    ]
    path = write_episodes(tmp_path / "d.hdf5", eps, {"language_instruction": "pick it", "env_args": {"a": 1}})
    back = read_episodes(path)
    assert [b.name for b in back] == ["demo_0", "demo_1"]
    for e, b in zip(eps, back, strict=True):
        np.testing.assert_array_equal(b.actions, e.actions)
        np.testing.assert_array_equal(b.obs["state"], e.obs["state"])
        np.testing.assert_array_equal(b.states, e.states)
        assert b.attrs["language_instruction"] == "pick it"
    assert not list(tmp_path.glob(".*tmp"))


def test_directory_and_npz(tmp_path):
    np.savez(tmp_path / "a.npz", actions=np.ones((3, 7)), **{"obs/state": np.zeros((3, 2))})
    np.savez(tmp_path / "b.npz", **{"demo_0/actions": np.ones((4, 7)), "demo_1/actions": np.ones((2, 7))})
    eps = read_episodes(tmp_path)
    assert [e.name for e in eps] == ["a/a", "b/demo_0", "b/demo_1"]
    assert eps[0].obs["state"].shape == (3, 2)


def test_a_folder_skips_an_empty_task_file_but_an_empty_file_alone_is_an_error(tmp_path, capsys):
    # `tempovla generate` leaves an empty file for a task that kept nothing; the folder is still a dataset
    np.savez(tmp_path / "a.npz", actions=np.ones((3, 7)))
    with h5py.File(tmp_path / "b.hdf5", "w") as f:
        f.create_group("data")
    assert [e.name for e in read_episodes(tmp_path)] == ["a/a"]
    err = capsys.readouterr().err
    assert "warning: skipping" in err and "b.hdf5" in err
    with pytest.raises(ValueError, match=r"b\.hdf5: group 'data' holds no demonstrations"):
        read_episodes(tmp_path / "b.hdf5")
    (tmp_path / "a.npz").unlink()
    with pytest.raises(ValueError, match="no file of the directory holds a demonstration"):
        read_episodes(tmp_path)


def test_truncated_file_names_the_file(tmp_path):
    path = tmp_path / "cut.hdf5"
    data = bundled_path("wipe").read_bytes()
    path.write_bytes(data[: len(data) // 3])
    with pytest.raises(ValueError, match=r"cut\.hdf5"):
        read_episodes(path)


def test_missing_key_is_named(tmp_path):
    path = tmp_path / "nokey.hdf5"
    with h5py.File(path, "w") as f:
        f.create_dataset("data/demo_0/states", data=np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"nokey.hdf5: missing key 'data/demo_0/actions'"):
        read_episodes(path)
    with h5py.File(tmp_path / "nodata.hdf5", "w") as f:
        f.create_dataset("x", data=np.zeros(2))
    with pytest.raises(ValueError, match="missing group 'data'"):
        read_episodes(tmp_path / "nodata.hdf5")


def test_length_mismatch_and_unknown_suffix(tmp_path):
    with h5py.File(tmp_path / "bad.hdf5", "w") as f:
        f.create_dataset("data/demo_0/actions", data=np.zeros((3, 7)))
        f.create_dataset("data/demo_0/obs/state", data=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="3 actions but 2 obs/state"):
        read_episodes(tmp_path / "bad.hdf5")
    (tmp_path / "x.csv").write_text("1")
    with pytest.raises(ValueError, match=r"unsupported file type '\.csv'"):
        read_episodes(tmp_path / "x.csv")


def test_an_observation_key_with_a_slash_reads_back_from_its_nested_group(tmp_path):
    # h5py stores obs/view/agentview as a group "view" holding "agentview"; reading it must not trip on the group
    frames = np.arange(3 * 4 * 4 * 3, dtype=np.uint8).reshape(3, 4, 4, 3)
    with h5py.File(tmp_path / "d.hdf5", "w") as f:
        g = f.create_group("data/demo_0")
        g["actions"] = np.zeros((3, 7))
        g.create_dataset("obs/agentview_rgb", data=frames, chunks=(1, 4, 4, 3), compression="gzip")
        g["obs/view/agentview"] = frames[:, ::-1]
    (ep,) = read_episodes(tmp_path / "d.hdf5")
    assert sorted(ep.obs) == ["agentview_rgb", "view/agentview"]
    np.testing.assert_array_equal(ep.obs["agentview_rgb"], frames)
    np.testing.assert_array_equal(ep.obs["view/agentview"], frames[:, ::-1])
