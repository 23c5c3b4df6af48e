"""``replay`` on the real simulator: 1x reproduces the demo, JSON schema, bad files, a crash is a failure."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("libero.libero", reason="needs the sim extra: pip install -e '.[sim]'")
h5py = pytest.importorskip("h5py")

from tempovla.eval import replay as replay_mod  # noqa: E402
from tempovla.eval.replay import ReplayConfig, format_table, replay  # noqa: E402
from tempovla.expert.generate import GenerateConfig, generate  # noqa: E402

pytestmark = pytest.mark.sim
KEYS = {
    "speed",
    "data_ratio",
    "successes",
    "episodes",
    "success_rate",
    "motion_error",
    "controller_gap_pos",
    "controller_gap_rot",
    "clipped_fraction",
}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("replay")
    generate(GenerateConfig("libero_object", 1, str(out), tasks=(0,), seed=7, max_attempts=3), show_progress=False)
    return out


def test_replay_at_1x_reproduces_the_demo(dataset: Path) -> None:
    res = replay(ReplayConfig(str(dataset), speeds=(1.0,)), show_progress=False)
    (s,) = res["speeds"]
    assert set(s) == KEYS
    assert s["success_rate"] == 1.0 and s["data_ratio"] == 1.0 and s["motion_error"] == 0.0
    assert 0.0 < s["controller_gap_pos"] < 0.05 and 0.0 <= s["clipped_fraction"] <= 1.0
    assert "| 1 | 1.00 | 1/1 | 100.0 |" in format_table(res)


def test_a_lerobot_export_replays_like_its_hdf5(dataset: Path, tmp_path: Path) -> None:
    pytest.importorskip("pyarrow")
    from tempovla.data import read_episodes
    from tempovla.data.lerobot import export_lerobot

    exported = export_lerobot(read_episodes(dataset), tmp_path / "lr", "local/replay")
    from_hdf5 = replay(ReplayConfig(str(dataset), speeds=(1.0,)), show_progress=False)
    from_lerobot = replay(ReplayConfig(str(exported), speeds=(1.0,)), show_progress=False)
    # at 1x re-timing is the identity: the same states and actions give the same successes and gap (LeRobot stores
    # actions as float32, hence the last digits of the gap)
    (a,), (b,) = from_lerobot["speeds"], from_hdf5["speeds"]
    assert a["successes"] == b["successes"] == 1 and a["episodes"] == b["episodes"]
    assert a == pytest.approx(b, rel=1e-6)


def test_a_simulator_crash_is_a_failure_with_its_reason(dataset: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*args, **kwargs):
        raise RuntimeError("mujoco exploded")

    monkeypatch.setattr(replay_mod, "replay_actions", boom)
    res = replay(ReplayConfig(str(dataset), speeds=(1.0, 1.5)), show_progress=False)
    assert [s["successes"] for s in res["speeds"]] == [0, 0]
    assert all("mujoco exploded" in r["reason"] for r in res["per_episode"])


def _copy_without(src: Path, dst: Path, drop: str | None = None, width: int | None = None) -> Path:
    with h5py.File(next(src.glob("*.hdf5")), "r") as f, h5py.File(dst, "w") as g:
        f.copy("data", g)
        if drop:
            del g["data/demo_0"][drop]
        if width:
            a = g["data/demo_0/actions"][()]
            del g["data/demo_0/actions"]
            g["data/demo_0/actions"] = a[:, :width]
    return dst


def test_file_without_states_is_rejected(dataset: Path, tmp_path: Path) -> None:
    bad = _copy_without(dataset, tmp_path / "nostates.hdf5", drop="states")
    with pytest.raises(ValueError, match=r"nostates\.hdf5.*no stored simulator states"):
        replay(ReplayConfig(str(bad), speeds=(1.0,)), show_progress=False)


def test_action_width_mismatch_is_rejected(dataset: Path, tmp_path: Path) -> None:
    bad = _copy_without(dataset, tmp_path / "narrow.hdf5", width=6)
    with pytest.raises(ValueError, match=r"narrow\.hdf5.*width 6"):
        replay(ReplayConfig(str(bad), speeds=(1.0,)), show_progress=False)


@pytest.mark.slow
def test_retimed_replay_across_speeds(dataset: Path) -> None:
    res = replay(ReplayConfig(str(dataset), speeds=(0.75, 1.25), mode="paper"), show_progress=False)
    for s in res["speeds"]:
        assert s["data_ratio"] == pytest.approx(s["speed"], rel=0.2)
        assert s["motion_error"] < 1e-9
    assert np.isfinite([s["controller_gap_rot"] for s in res["speeds"]]).all()


def test_demo_commands_leave_re_timing_headroom(dataset: Path) -> None:
    """The experts cap every translation axis (issue 15): a 2x re-timing, which sums two steps, stays inside the
    controller's [-1, 1] wherever it does not straddle a segment boundary."""
    from tempovla.data import read_episodes
    from tempovla.expert.pace import HUMAN_PACE, idle_mask

    (ep,) = read_episodes(dataset, load_obs=False)
    assert np.abs(ep.actions[:, :3]).max() <= HUMAN_PACE.axis_cap + 1e-9
    close = int(np.argmax(ep.actions[:, 6] > 0))
    moving = np.nonzero(~idle_mask(ep.actions[close:]))[0]
    # the hand stays still after the close command while the fingers close (at least 4 steps, until they stop)
    # and then for a reaction time: a 2x copy gets half of that still time
    assert moving[0] >= 4 + HUMAN_PACE.grasp_dwell[0]


@pytest.mark.slow
def test_the_demo_survives_fast_re_timing(dataset: Path) -> None:
    """The issue-15 property itself: the demo replayed open-loop at 1.5x and 2x still succeeds (replays of the
    earlier experts' demos succeeded 1 time in 10 at 2x, docs/testbed.md)."""
    res = replay(ReplayConfig(str(dataset), speeds=(1.5, 2.0)), show_progress=False)
    assert [s["successes"] for s in res["speeds"]] == [1, 1]


def test_json_stdout_is_one_object(dataset: Path) -> None:
    """LIBERO prints on stdout while building suites; ``replay --json`` must still emit exactly one JSON object."""
    import json
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "tempovla.cli", "replay", str(dataset), "--speeds", "1", "--json"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    res = json.loads(out)
    assert [s["success_rate"] for s in res["speeds"]] == [1.0]
    assert res["failures"] == []


def test_empty_task_files_are_skipped_with_their_index_kept(tmp_path: Path, capsys) -> None:
    # files 0 and 2 hold nothing (tasks that kept no demo), file 1 one demo: it keeps index 1, which seeds its re-timing
    for name in ("t0.hdf5", "t1.hdf5", "t2.hdf5"):
        with h5py.File(tmp_path / name, "w") as f:
            data = f.create_group("data")
            data.attrs["suite"], data.attrs["task_index"] = "libero_object", 0
            if name == "t1.hdf5":
                data.create_dataset("demo_0/actions", data=np.zeros((5, 7)))
                data.create_dataset("demo_0/states", data=np.zeros((5, 3)))
    files = sorted(tmp_path.glob("*.hdf5"))
    assert replay_mod._replayable(files, None) == [(1, files[1])]
    assert capsys.readouterr().err.count("warning: skipping") == 2
    with pytest.raises(ValueError, match="holds no demonstrations"):
        replay_mod._replayable([files[0]], None)
    with pytest.raises(ValueError, match=r"no file of .* holds a demonstration"):
        replay_mod._replayable([files[0], files[2]], None)


def test_iter_units_keeps_the_folder_index_skips_empty_files_and_filters(tmp_path: Path, capsys) -> None:
    # the tools (tools/joint_limits.py) walk a folder with iter_units: file i
    # must come with index i, the one replay seeds its re-timing with, whatever is skipped or filtered before it
    for name, n in (("t0.hdf5", 0), ("t1.hdf5", 2), ("t2.hdf5", 1)):
        with h5py.File(tmp_path / name, "w") as f:
            data = f.create_group("data")
            data.attrs["suite"], data.attrs["task_index"] = "libero_object", int(name[1])
            for d in range(n):
                data.create_dataset(f"demo_{d}/actions", data=np.zeros((5, 7)))
                data.create_dataset(f"demo_{d}/states", data=np.zeros((5, 3)))
    got = [(i, p.name, suite, task, len(eps)) for i, p, suite, task, eps in replay_mod.iter_units(tmp_path)]
    assert got == [(1, "t1.hdf5", "libero_object", 1, 2), (2, "t2.hdf5", "libero_object", 2, 1)]
    assert capsys.readouterr().err.count("warning: skipping") == 1
    assert [(i, len(eps)) for i, _, _, _, eps in replay_mod.iter_units(tmp_path, episodes=1, files={1})] == [(1, 1)]
    with h5py.File(tmp_path / "t3.hdf5", "w") as f:  # not empty but unreadable for a replay: an error, not a skip
        data = f.create_group("data")
        data.attrs["suite"], data.attrs["task_index"] = "libero_object", 3
        data.create_dataset("demo_0/actions", data=np.zeros((5, 6)))
        data.create_dataset("demo_0/states", data=np.zeros((5, 3)))
    with pytest.raises(ValueError, match="actions of width 6"):
        list(replay_mod.iter_units(tmp_path))
