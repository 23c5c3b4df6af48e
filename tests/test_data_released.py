"""LIBERO's released HDF5 layout and LeRobot's LIBERO v3 layout in, without the simulator: the naming maps, exact
round trips, a file written the way LIBERO's create_dataset.py writes it, the training state composed from several
keys, and bad input as one line naming the value."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import h5py
import numpy as np
import pytest

from released_layouts import lerobot_libero_episodes, tempovla_episodes, write_lerobot_libero
from tempovla.data import obs_names as names
from tempovla.data import read_episodes, write_episodes
from tempovla.data.libero_release import write_libero_release

RELEASED_OBS = {"agentview_rgb", "eye_in_hand_rgb", "ee_pos", "ee_ori", "ee_states", "gripper_states"}


# ------------------------------------------------------------------------------------------------------ naming maps
def test_axis_angle_is_robosuites_bit_for_bit_and_leaves_its_input_alone():
    tu = pytest.importorskip("robosuite.utils.transform_utils")
    rng = np.random.default_rng(0)
    quats = rng.normal(size=(200, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    quats[0] = [0, 0, 0, 1]  # the zero rotation
    quats[1] = [0, 0, 0, 1 + 1e-12]  # robosuite clips w in place: ours must not change the caller's array
    before = quats.copy()
    ours = names.axisangle(quats)
    np.testing.assert_array_equal(quats, before)
    theirs = np.stack([tu.quat2axisangle(q.copy()) for q in quats])
    np.testing.assert_array_equal(ours, theirs)
    # and it is what it says: the norm is the rotation angle
    assert math.isclose(np.linalg.norm(ours[5]), 2 * math.acos(quats[5, 3]), rel_tol=1e-12)


def test_the_orientations_are_exact_flips_of_robosuites_render():
    raw_img = np.arange(2 * 3 * 4 * 3, dtype=np.uint8).reshape(2, 3, 4, 3)
    np.testing.assert_array_equal(names.flip_vertical(raw_img)[:, 0], raw_img[:, -1])
    np.testing.assert_array_equal(names.flip_vertical(names.flip_vertical(raw_img)), raw_img)
    np.testing.assert_array_equal(names.rotate_180(raw_img)[:, 0, 0], raw_img[:, -1, -1])
    np.testing.assert_array_equal(names.rotate_180(names.rotate_180(raw_img)), raw_img)
    raw = {
        "robot0_eef_pos": np.array([0.1, 0.2, 0.3]),
        "robot0_eef_quat": np.array([0.0, 0.0, math.sin(0.25), math.cos(0.25)]),
        "robot0_gripper_qpos": np.array([0.04, -0.04]),
        "robot0_joint_pos": np.arange(7.0),
        "agentview_image": raw_img[0],
        "robot0_eye_in_hand_image": raw_img[1],
    }
    libero = names.libero_obs(raw)
    assert set(libero) == RELEASED_OBS | {"joint_states"}
    np.testing.assert_array_equal(libero["agentview_rgb"], raw_img[0])  # the released files keep the raw render
    np.testing.assert_allclose(libero["ee_ori"], [0, 0, 0.5], atol=1e-15)  # 0.5 rad about z
    np.testing.assert_array_equal(libero["ee_states"], np.concatenate([libero["ee_pos"], libero["ee_ori"]]))
    lerobot = names.lerobot_obs(raw)
    assert set(lerobot) == {"observation.state", "observation.images.image", "observation.images.image2"}
    assert lerobot["observation.state"].dtype == np.float32 and lerobot["observation.state"].shape == (8,)
    np.testing.assert_array_equal(lerobot["observation.images.image2"], raw_img[1][::-1, ::-1])
    ours = names.tempovla_cameras(raw)
    np.testing.assert_array_equal(ours["agentview_rgb"], raw_img[0][::-1])
    # a tempovla-named observation turns back into the raw render exactly
    np.testing.assert_array_equal(names.raw_from_tempovla(ours)["agentview_image"], raw_img[0])
    np.testing.assert_array_equal(names.robot_states(raw), [0.04, -0.04, 0.1, 0.2, 0.3, *raw["robot0_eef_quat"]])


def test_an_unknown_naming_is_one_line_with_the_choices():
    with pytest.raises(ValueError, match=r"^unknown observation naming 'libro' \(did you mean 'libero'\?\); expected"):
        names.check_obs_names("libro")


# ------------------------------------------------------------------------------------------------ released HDF5
def test_released_layout_round_trip_is_exact(tmp_path):
    eps = tempovla_episodes()
    path = write_libero_release(tmp_path / "pick_up_the_soup_demo.hdf5", eps)
    back = read_episodes(path)
    assert [b.name for b in back] == ["demo_0", "demo_1"]
    for b, e in zip(back, eps, strict=True):
        np.testing.assert_array_equal(b.actions, e.actions)
        np.testing.assert_array_equal(b.states, e.states)
        assert set(b.obs) == RELEASED_OBS  # no joint_states: our demos carry no robot0_joint_pos
        np.testing.assert_array_equal(b.obs["agentview_rgb"], e.obs["agentview_rgb"][:, ::-1])
        np.testing.assert_array_equal(b.obs["ee_pos"], e.obs["robot0_eef_pos"])
        np.testing.assert_array_equal(b.obs["ee_ori"], names.axisangle(e.obs["robot0_eef_quat"]))
        np.testing.assert_array_equal(b.obs["gripper_states"], e.obs["robot0_gripper_qpos"])
        assert b.extras["robot_states"].shape == (len(e), 9)
        np.testing.assert_array_equal(b.extras["dones"], [0] * (len(e) - 1) + [1])
        assert b.attrs["language_instruction"] == "pick up the soup" and b.attrs["obs_names"] == "libero"
        assert b.attrs["bddl_file_name"] == "libero/libero/bddl_files/libero_object/x.bddl"
        np.testing.assert_array_equal(b.attrs["init_state"], e.states[0])
    with h5py.File(path) as f:
        attrs = f["data"].attrs
        assert set(json.loads(attrs["problem_info"])) == {"problem_name", "domain_name", "language_instruction"}
        env_args = json.loads(attrs["env_args"])
        assert {"suite", "task_index"}.isdisjoint(env_args["env_kwargs"])  # LIBERO's files have neither
        assert attrs["num_demos"] == 2 and attrs["total"] == 24 and attrs["macros_image_convention"] == "opengl"
    # released again from released episodes: the same arrays
    again = read_episodes(write_libero_release(tmp_path / "again" / "pick_up_the_soup_demo.hdf5", back))
    for a, b in zip(again, back, strict=True):
        assert a.obs.keys() == b.obs.keys() and all(np.array_equal(a.obs[k], b.obs[k]) for k in a.obs)


def test_a_file_as_libero_create_dataset_writes_it_is_read(tmp_path):
    """Written here with h5py the way LIBERO's scripts/create_dataset.py does, not by our writer."""
    rng = np.random.default_rng(1)
    path = tmp_path / "KITCHEN_SCENE1_open_the_drawer_demo.hdf5"
    with h5py.File(path, "w") as f:
        grp = f.create_group("data")
        grp.attrs["env_name"] = "Libero_Kitchen_Tabletop_Manipulation"
        grp.attrs["problem_info"] = json.dumps(
            {
                "problem_name": "libero_kitchen_tabletop_manipulation",
                "domain_name": "robosuite",
                "language_instruction": ["open ", "the drawer"],
            }
        )
        grp.attrs["macros_image_convention"] = "opengl"
        grp.attrs["bddl_file_name"] = "libero/libero/bddl_files/libero_90/KITCHEN_SCENE1_open_the_drawer.bddl"
        grp.attrs["env_args"] = json.dumps({"type": 1, "env_kwargs": {"camera_heights": 128}})
        for i, t in enumerate((5, 8)):
            ep = grp.create_group(f"demo_{i}")
            obs = ep.create_group("obs")
            for key, shape in (("gripper_states", 2), ("joint_states", 7), ("ee_states", 6)):
                obs.create_dataset(key, data=rng.normal(size=(t, shape)))
            obs.create_dataset("ee_pos", data=obs["ee_states"][:, :3])
            obs.create_dataset("ee_ori", data=obs["ee_states"][:, 3:])
            obs.create_dataset("agentview_rgb", data=rng.integers(0, 256, (t, 4, 4, 3), dtype=np.uint8))
            ep.create_dataset("actions", data=rng.normal(size=(t, 7)))
            ep.create_dataset("states", data=rng.normal(size=(t, 30)))
            ep.create_dataset("robot_states", data=rng.normal(size=(t, 9)))
            ep.create_dataset("rewards", data=np.eye(t, dtype=np.uint8)[-1])
            ep.create_dataset("dones", data=np.eye(t, dtype=np.uint8)[-1])
            ep.attrs["num_samples"] = t
            ep.attrs["model_file"] = "<mujoco/>"
            ep.attrs["init_state"] = ep["states"][0]
        grp.attrs["num_demos"] = 2
        grp.attrs["total"] = 13
    # a folder of them, as LIBERO ships a suite
    eps = read_episodes(tmp_path)
    assert [e.name for e in eps] == [f"KITCHEN_SCENE1_open_the_drawer_demo/demo_{i}" for i in (0, 1)]
    assert [len(e) for e in eps] == [5, 8]
    assert eps[0].attrs["language_instruction"] == "open the drawer"  # LIBERO's reader joins the list form
    assert eps[0].attrs["problem_name"] == "libero_kitchen_tabletop_manipulation"
    assert eps[1].extras["robot_states"].shape == (8, 9)
    assert set(eps[0].obs) == {"gripper_states", "joint_states", "ee_states", "ee_pos", "ee_ori", "agentview_rgb"}


def test_training_state_is_composed_from_the_released_keys_in_order(tmp_path):
    from tempovla.policy.dataset import prepare_demos
    from tempovla.retime import ActionLayout

    eps = read_episodes(write_libero_release(tmp_path / "t_demo.hdf5", tempovla_episodes()))
    layout = ActionLayout.preset("libero")
    keys = ("ee_pos", "ee_ori", "gripper_states")
    demos = prepare_demos(eps, layout, state_keys=keys)
    want = np.concatenate([eps[0].obs[k] for k in keys], axis=1).astype(np.float32)
    np.testing.assert_array_equal(demos[0].states, want)
    assert demos[0].state_keys == keys and demos[0].obs_names == "libero"
    # the released naming's own state when no key is given; a single key is used as it is
    assert prepare_demos(eps, layout)[0].state_keys == keys
    assert prepare_demos(eps, layout, state_key="ee_states")[0].states.shape == (12, 6)
    with pytest.raises(ValueError, match=r"^episode 'demo_0' has no state key 'ee_quat'; available keys: agentv"):
        prepare_demos(eps, layout, state_keys=("ee_pos", "ee_quat"))
    with pytest.raises(ValueError, match=r"^episode 'demo_0' has no obs/wrist; available keys: agentview_rgb, "):
        prepare_demos(eps, layout, state_keys=keys, image_keys=("wrist",))
    mixed = [*eps, *tempovla_episodes(1)]
    with pytest.raises(ValueError, match=r"in the 'tempovla' observation naming, episode 'demo_0' in 'libero'"):
        prepare_demos(mixed, layout)


def test_state_key_and_state_keys_are_one_or_the_other():
    from tempovla.policy.config import ModelConfig, TrainConfig

    with pytest.raises(ValueError, match=r"^state_key 'ee_pos' and state_keys ee_ori are both given; give one$"):
        TrainConfig(state_key="ee_pos", state_keys=("ee_ori",))
    with pytest.raises(ValueError, match="repeated"):
        TrainConfig(state_keys=("ee_pos", "ee_pos"))
    with pytest.raises(ValueError, match="unknown observation naming 'hdf5'"):
        ModelConfig(obs_names="hdf5")
    # an older run's config (no state_keys, no obs_names) reads as the tempovla naming
    assert ModelConfig.from_dict({"horizon": 4}).obs_names == "tempovla"


def test_the_composed_state_transform_and_its_error():
    from tempovla.policy.transforms import observation_inputs

    obs = {"ee_pos": np.ones(3), "ee_ori": np.zeros(3), "gripper_states": np.full(2, 2.0), "robot0_eef_pos": 0}
    inputs = observation_inputs((), "go", ("ee_pos", "ee_ori", "gripper_states"))(obs)
    assert set(inputs) == {"state", "instruction"}
    np.testing.assert_array_equal(inputs["state"], [1, 1, 1, 0, 0, 0, 2, 2])
    assert inputs["state"].dtype == np.float32
    with pytest.raises(ValueError, match=r"^the observation has no state key 'ee_pos'; available keys: a, state$"):
        observation_inputs((), "go", ("ee_pos",))({"state": np.zeros(2), "a": 1})


def test_export_format_libero_cli(tmp_path):
    src = tmp_path / "gen.hdf5"
    eps = tempovla_episodes()
    write_episodes(src, eps, {k: v for k, v in eps[0].attrs.items()})
    cmd = [sys.executable, "-m", "tempovla.cli", "export", str(src), "--format", "libero", "--out", str(tmp_path / "o")]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "wrote 2 episodes, 24 frames, 1 tasks" in res.stdout
    back = read_episodes(tmp_path / "o" / "pick_up_the_soup_demo.hdf5")
    np.testing.assert_array_equal(back[1].actions, eps[1].actions)
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and len(again.stderr.strip().splitlines()) == 1 and "already exists" in again.stderr


# ------------------------------------------------------------------------------------------------ LeRobot LIBERO
def test_a_lerobot_libero_dataset_reads_without_our_sidecar(tmp_path):
    pytest.importorskip("pyarrow")
    pytest.importorskip("PIL")
    eps = tempovla_episodes()
    root = write_lerobot_libero(eps, tmp_path / "ds")
    back = read_episodes(root)
    want = lerobot_libero_episodes(eps)
    assert [b.name for b in back] == ["episode_0", "episode_1"]
    for b, w in zip(back, want, strict=True):
        assert set(b.obs) == {"observation.state", "observation.images.image", "observation.images.image2"}
        assert b.attrs["obs_names"] == "lerobot" and b.attrs["language_instruction"] == "pick up the soup"
        np.testing.assert_array_equal(b.obs["observation.state"], w.obs["state"])
        np.testing.assert_array_equal(b.obs["observation.images.image"], w.obs["image"])  # PNG is lossless
        np.testing.assert_array_equal(b.actions, w.actions)
        assert b.states is None
    from tempovla.policy.dataset import prepare_demos
    from tempovla.retime import ActionLayout

    demos = prepare_demos(back, ActionLayout.preset("libero"), image_keys=("observation.images.image",))
    assert demos[0].state_keys == ("observation.state",) and demos[0].obs_names == "lerobot"


def test_a_video_feature_or_another_version_is_one_line(tmp_path):
    pytest.importorskip("pyarrow")
    pytest.importorskip("PIL")
    from tempovla.policy.dataset import prepare_demos
    from tempovla.retime import ActionLayout

    root = write_lerobot_libero(tempovla_episodes(images=False), tmp_path / "ds")
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["features"]["observation.images.image"] = {"dtype": "video", "shape": [256, 256, 3], "names": None}
    info_path.write_text(json.dumps(info))
    eps = read_episodes(root)
    assert eps[0].attrs["video_features"] == ["observation.images.image"]
    with pytest.raises(ValueError, match=r"camera 'observation.images.image' is stored as video \(mp4\), which"):
        prepare_demos(eps, ActionLayout.preset("libero"), image_keys=("observation.images.image",))
    info_path.write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    with pytest.raises(ValueError, match=r"codebase_version 'v2.1'; tempovla reads v3.x"):
        read_episodes(root)


def test_a_served_run_announces_its_state_keys_with_widths_and_its_naming():
    pytest.importorskip("websockets")
    from tempovla.policy.config import ModelConfig, TrainConfig
    from tempovla.serve.server import model_metadata

    cfg = ModelConfig(state_dim=8, state_keys=("ee_pos", "ee_ori", "gripper_states"), obs_names="libero")
    meta = model_metadata(cfg, TrainConfig())
    assert meta["state_keys"] == [["ee_pos", 3], ["ee_ori", 3], ["gripper_states", 2]]
    assert meta["obs_names"] == "libero"
    lerobot = ModelConfig(state_dim=8, state_keys=("observation.state",), obs_names="lerobot")
    assert model_metadata(lerobot, TrainConfig())["state_keys"] == [["observation.state", 8]]
    assert model_metadata(ModelConfig(state_dim=9), TrainConfig())["state_keys"] is None  # the flat state
    with pytest.raises(ValueError, match=r"^cannot serve a state composed of ee_pos, my_key: the width of my_key"):
        model_metadata(ModelConfig(state_dim=9, state_keys=("ee_pos", "my_key")), TrainConfig())
