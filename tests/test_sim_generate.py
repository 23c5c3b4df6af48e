"""``generate`` on the real simulator: file format, atomic + resumable, bit-identical per seed, interruption."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("libero.libero", reason="needs the sim extra: pip install -e '.[sim]'")
h5py = pytest.importorskip("h5py")

from tempovla.expert.generate import GenerateConfig, generate  # noqa: E402

pytestmark = pytest.mark.sim


def _digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.hdf5"))}


@pytest.fixture(scope="module")
def one_episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("gen1")
    generate(GenerateConfig("libero_object", 1, str(out), tasks=(0,), seed=7, max_attempts=3), show_progress=False)
    return out


def test_file_format(one_episode: Path) -> None:
    (path,) = one_episode.glob("*.hdf5")
    with h5py.File(path, "r") as f:
        data = f["data"]
        a = dict(data.attrs)
        assert a["tempovla_format"] == 1 and a["suite"] == "libero_object" and a["task_index"] == 0
        assert a["layout"] == "libero" and a["seed"] == 7 and a["num_demos"] == 1
        assert a["language_instruction"] == "pick up the alphabet soup and place it in the basket"
        json.loads(a["env_args"])
        keys = json.loads(a["state_keys"])
        demo = data["demo_0"]
        t = demo["actions"].shape[0]
        assert demo["actions"].shape == (t, 7) and a["total"] == t
        assert demo["states"].shape[0] == t and demo["rewards"].shape == (t,) and demo["dones"][-1] == 1
        assert demo["obs/state"].shape == (t, sum(w for _, w in keys)) and demo["obs/state"].dtype == np.float32
        for k in ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "alphabet_soup_1_pos"):
            assert demo[f"obs/{k}"].shape[0] == t
        assert 60 < t < 600
    assert not any(p.name.endswith(".tmp") for p in one_episode.rglob("*"))


def test_rerun_is_a_no_op(one_episode: Path) -> None:
    before = _digest(one_episode)
    summaries = generate(
        GenerateConfig("libero_object", 1, str(one_episode), tasks=(0,), seed=7, max_attempts=3), show_progress=False
    )
    assert summaries[0]["kept"] == 1
    assert _digest(one_episode) == before


def test_resuming_with_other_settings_is_refused_and_changes_nothing(one_episode: Path) -> None:
    before = _digest(one_episode)
    with pytest.raises(ValueError, match=r"episodes_per_task=1 \(asked 5\).*another --out"):
        generate(GenerateConfig("libero_object", 5, str(one_episode), tasks=(0,), seed=7), show_progress=False)
    with pytest.raises(ValueError, match=r"seed=7 \(asked 8\)"):
        generate(
            GenerateConfig("libero_object", 1, str(one_episode), tasks=(0,), seed=8, max_attempts=3),
            show_progress=False,
        )
    assert _digest(one_episode) == before


def test_readable_by_the_data_layer(one_episode: Path) -> None:
    from tempovla.data import read_episodes

    (ep,) = read_episodes(one_episode)
    assert ep.states is not None and ep.actions.shape[1] == 7 and "state" in ep.obs


def test_out_of_range_task_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="out of range"):
        generate(GenerateConfig("libero_object", 1, str(tmp_path), tasks=(12,)), show_progress=False)


@pytest.mark.slow
def test_interrupted_then_rerun_equals_uninterrupted(tmp_path: Path) -> None:
    """Kill generate mid-run (SIGKILL), run the same command again: the files equal an uninterrupted run's."""
    cmd = [
        sys.executable,
        "-m",
        "tempovla.expert.cli",
        "generate",
        "--suite",
        "libero_object",
        "--episodes-per-task",
        "2",
        "--tasks",
        "1",
        "--seed",
        "3",
        "--no-progress",
    ]
    straight = tmp_path / "straight"
    subprocess.run([*cmd, "--out", str(straight)], check=True, capture_output=True)

    broken = tmp_path / "broken"
    proc = subprocess.Popen([*cmd, "--out", str(broken)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and not list((broken / ".partial").rglob("attempt_*.npz")):
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not list(broken.glob("*.hdf5")), "the task file must not appear before the task is complete"
    subprocess.run([*cmd, "--out", str(broken)], check=True, capture_output=True)
    assert _digest(broken) == _digest(straight) and len(_digest(straight)) == 1


@pytest.mark.slow
def test_workers_give_the_same_bytes(tmp_path: Path) -> None:
    one, two = tmp_path / "one", tmp_path / "two"
    generate(GenerateConfig("libero_object", 1, str(one), tasks=(2, 3), seed=5, workers=1), show_progress=False)
    generate(GenerateConfig("libero_object", 1, str(two), tasks=(2, 3), seed=5, workers=2), show_progress=False)
    assert _digest(one) == _digest(two) and len(_digest(one)) == 2


def test_a_finished_attempt_of_another_kind_is_not_reused(tmp_path: Path) -> None:
    from tempovla.expert.generate import _check_shard

    old = tmp_path / "attempt_00000.npz"
    np.savez(old, success=np.array(True), reason=np.array(""), attempt=np.array(0), init_index=np.array(0))
    cfg = GenerateConfig("libero_object", 1, str(tmp_path))
    with np.load(old) as z, pytest.raises(ValueError, match="written by an older tempovla"):
        _check_shard(cfg, old, z)
    sampled = tmp_path / "attempt_00001.npz"
    np.savez(
        sampled, success=np.array(True), init_index=np.array(-1), init_state=np.zeros(3), success_hold=np.array(10)
    )
    with np.load(sampled) as z:
        _check_shard(cfg, sampled, z)  # made as this run makes them
        with pytest.raises(ValueError, match=r"init_states='sampled' \(asked 'fixed'\)"):
            _check_shard(GenerateConfig("libero_object", 1, str(tmp_path), init_states="fixed"), sampled, z)
    with pytest.raises(ValueError, match="--init-states must be one of sampled, fixed, got 'random'"):
        GenerateConfig("libero_object", 1, str(tmp_path), init_states="random")
