"""LIBERO's released data against the real simulator: the env emits the released files' and LeRobot's observation
names exactly, a released-layout fixture made here from a generated demo replays to its success, and a policy trained
on it (or on a LeRobot-LIBERO fixture) is evaluated with the observation names it learned from."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("libero.libero", reason="needs the sim extra: pip install -e '.[sim]'")

from tempovla.data import read_episodes
from tempovla.data.obs_names import SCENE_VIEW
from tempovla.sim.env import init_states, make_env

pytestmark = pytest.mark.sim
STATE_KEYS = "ee_pos,ee_ori,gripper_states"


def _cli(*args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run(
        [sys.executable, "-m", "tempovla.cli", *args], capture_output=True, text=True, timeout=timeout, env=env
    )


def _obs(naming: str, images: bool = False) -> dict[str, np.ndarray]:
    with make_env("libero_object", 0, images=images, obs_names=naming) as env:
        return env.reset(init_states("libero_object", 0)[3])


def test_the_state_keys_of_every_naming_agree_at_one_sim_state():
    tu = pytest.importorskip("robosuite.utils.transform_utils")
    ours, libero, lerobot = _obs("tempovla"), _obs("libero"), _obs("lerobot")
    assert "state" not in libero and "state" not in lerobot  # a policy of another naming fails on the missing key
    np.testing.assert_array_equal(libero["robot0_eef_pos"], ours["robot0_eef_pos"])  # the same sim state
    # our flat state starts with eef position (3), quaternion (4), gripper qpos (2): the released keys are those
    np.testing.assert_array_equal(libero["ee_pos"].astype(np.float32), ours["state"][0:3])
    np.testing.assert_array_equal(libero["gripper_states"].astype(np.float32), ours["state"][7:9])
    np.testing.assert_array_equal(libero["ee_ori"], tu.quat2axisangle(ours["robot0_eef_quat"].copy()))
    assert libero["joint_states"].shape == (7,)
    want = np.concatenate([libero["ee_pos"], libero["ee_ori"], libero["gripper_states"]]).astype(np.float32)
    np.testing.assert_array_equal(lerobot["observation.state"], want)


@pytest.mark.slow
def test_the_cameras_of_every_naming_are_exact_flips_of_one_render():
    os.environ.setdefault("MUJOCO_GL", "egl")
    ours, libero, lerobot = _obs("tempovla", True), _obs("libero", True), _obs("lerobot", True)
    assert libero["agentview_rgb"].shape == (128, 128, 3)  # the released files' resolution
    for a, b in (("agentview_rgb", "observation.images.image"), ("eye_in_hand_rgb", "observation.images.image2")):
        np.testing.assert_array_equal(libero[a], ours[a][::-1])  # released: robosuite's render, upside down
        np.testing.assert_array_equal(lerobot[b], ours[a][:, ::-1])  # LeRobot: the render rotated 180 degrees
    # what schedulers and videos watch is the same upright picture under every naming
    for obs in (ours, libero, lerobot):
        np.testing.assert_array_equal(obs[SCENE_VIEW], ours["agentview_rgb"])


@pytest.fixture(scope="module")
def released(tmp_path_factory) -> Path:
    """A generated demo (libero_object task 0, one episode, no cameras) exported to LIBERO's released layout."""
    root = tmp_path_factory.mktemp("released")
    res = _cli("generate", "--suite", "libero_object", "--tasks", "0", "--episodes-per-task", "1", "--out",
               str(root / "gen"), "--no-progress")  # fmt: skip
    assert res.returncode == 0, res.stderr
    res = _cli("export", str(root / "gen"), "--format", "libero", "--out", str(root / "libero"))
    assert res.returncode == 0, res.stderr
    return root


@pytest.mark.slow
def test_a_released_fixture_replays_to_its_success(released):
    ours = read_episodes(released / "gen")[0]
    files = sorted((released / "libero").glob("*_demo.hdf5"))
    assert [f.name for f in files] == ["pick_up_the_alphabet_soup_and_place_it_in_the_basket_demo.hdf5"]
    ep = read_episodes(files[0])[0]
    np.testing.assert_array_equal(ep.actions, ours.actions)
    np.testing.assert_array_equal(ep.states, ours.states)
    assert ep.attrs["problem_name"] == "libero_floor_manipulation"  # LIBERO's own BDDL parser (lower case)
    assert "suite" not in ep.attrs and "task_index" not in ep.attrs  # replay finds the task from bddl_file_name
    res = _cli("replay", str(released / "libero"), "--speeds", "1", "--json", "--per-episode", "--no-progress")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["speeds"][0]["successes"] == 1 and out["speeds"][0]["episodes"] == 1
    assert out["per_episode"][0]["steps"] == len(ep)  # succeeds at its last recorded action, as it was recorded


def _train_and_eval(data: Path, run: Path, *train_args: str) -> tuple[dict, dict]:
    res = _cli("train", "--data", str(data), "--preset", "tiny", "--steps", "3", "--batch-size", "8", "--speeds",
               "1", "--out", str(run), "--no-progress", "--threads", "1", *train_args)  # fmt: skip
    assert res.returncode == 0, res.stderr
    model = json.loads((run / "config.json").read_text())["model"]
    out = run.parent / f"{run.name}_eval.json"
    res = _cli("eval", "--run", str(run), "--suite", "libero_object", "--tasks", "0", "--episodes-per-task", "1",
               "--speeds", "1", "--max-steps", "10", "--json", str(out))  # fmt: skip
    assert res.returncode == 0, res.stderr
    return model, json.loads(out.read_text())["per_episode"][0]


@pytest.mark.slow
def test_a_policy_trained_on_the_released_layout_evaluates_with_its_names(released, tmp_path):
    model, episode = _train_and_eval(released / "libero", tmp_path / "run", "--state-keys", STATE_KEYS)
    assert model["state_keys"] == STATE_KEYS.split(",") and model["obs_names"] == "libero"
    assert model["state_dim"] == 8
    # the policy's keys are exactly what the env emitted: it ran its steps, no error
    assert episode["error"] in (None, "") and episode["obs_names"] == "libero" and episode["steps"] == 10


@pytest.mark.slow
def test_a_policy_trained_on_a_lerobot_libero_dataset_evaluates_with_its_names(released, tmp_path):
    pytest.importorskip("pyarrow")
    from released_layouts import write_lerobot_libero

    root = write_lerobot_libero(read_episodes(released / "gen"), tmp_path / "lerobot")
    model, episode = _train_and_eval(root, tmp_path / "run")
    assert model["state_keys"] == ["observation.state"] and model["obs_names"] == "lerobot"
    assert episode["error"] in (None, "") and episode["obs_names"] == "lerobot" and episode["steps"] == 10
