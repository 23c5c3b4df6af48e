"""``tempovla serve --lerobot``: a LeRobot checkpoint behind tempovla's server, on loopback, no mocks.

The observation a LeRobot LIBERO checkpoint is fed is checked against an independent computation of LeRobot's
convention (robosuite's render rotated 180 degrees; eef position, axis-angle, finger joints); the speed of each request
reaches a tempo policy; an upstream policy is served at 1x only; the speed-range rule refuses or clamps.
"""

import json
import os
import subprocess
import sys
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot_policy_tempo.serve import (
    LeRobotChunkModel,
    load_lerobot_model,
    load_lerobot_server,
    observation_convention,
)
from lerobot_policy_tempo.tiny import write_tiny_checkpoint

from tempovla_client import PolicyClient, RemoteError

INSTRUCTION = "pick up the milk and place it in the basket"


@pytest.fixture(scope="module")
def tempo_ckpt(tmp_path_factory):
    return write_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tempo", conditioning="text")


@pytest.fixture(scope="module")
def tempo_server(tempo_ckpt):
    srv = load_lerobot_server(tempo_ckpt, port=0).start()
    yield srv
    srv.stop()


def env_obs(seed=0, size=32):
    """What tempovla's simulator gives: LIBERO's raw keys and upright cameras (robosuite's render flipped once)."""
    rng = np.random.default_rng(seed)
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    raw_agent = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)  # robosuite's own (upside-down) render
    raw_wrist = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
    obs = {
        "robot0_eef_pos": rng.normal(size=3),
        "robot0_eef_quat": quat,
        "robot0_gripper_qpos": rng.normal(scale=0.02, size=2),
        "agentview_rgb": raw_agent[::-1].copy(),
        "eye_in_hand_rgb": raw_wrist[::-1].copy(),
        "state": np.zeros(40, np.float32),  # the simulator's flat state: not what this policy reads
    }
    return obs, raw_agent, raw_wrist


def axis_angle(q):
    """robosuite's quat2axisangle (x, y, z, w), written out independently."""
    w = np.clip(q[3], -1, 1)
    den = np.sqrt(1 - w * w)
    return np.zeros(3) if den < 1e-10 else q[:3] * 2 * np.arccos(w) / den


def test_a_lerobot_libero_checkpoint_is_fed_lerobots_own_libero_observation(tempo_ckpt):
    model = load_lerobot_model(tempo_ckpt)
    assert model.convention == "lerobot_libero"
    obs, raw_agent, raw_wrist = env_obs()
    wire = {"state": np.concatenate([obs[k] for k, _ in model.state_keys]).astype(np.float32)[None]}
    for key in ("agentview_rgb", "eye_in_hand_rgb"):
        wire[f"images/{key}"] = obs[key][None]
    batch = model.observation({**wire, "instruction": [INSTRUCTION]})
    want_state = np.concatenate([obs["robot0_eef_pos"], axis_angle(obs["robot0_eef_quat"]), obs["robot0_gripper_qpos"]])
    np.testing.assert_allclose(batch["observation.state"][0].numpy(), want_state, rtol=0, atol=1e-5)
    for feature, raw in (("observation.images.image", raw_agent), ("observation.images.image2", raw_wrist)):
        want = torch.from_numpy(raw[::-1, ::-1].copy()).permute(2, 0, 1).float() / 255  # rotated 180 degrees
        assert torch.equal(batch[feature][0], want)
    assert batch["task"] == [INSTRUCTION]


def test_the_convention_follows_the_feature_names_and_a_mix_is_refused():
    from lerobot.configs import FeatureType, PolicyFeature

    cam = PolicyFeature(FeatureType.VISUAL, (3, 8, 8))
    assert observation_convention({"observation.images.agentview_rgb": cam}) == "tempovla"
    assert observation_convention({"observation.images.image": cam, "observation.images.wrist_image": cam}) == (
        "lerobot_libero"
    )
    with pytest.raises(ValueError, match=r"camera features \['image', 'agentview_rgb'\] are neither"):
        observation_convention({"observation.images.image": cam, "observation.images.agentview_rgb": cam})
    with pytest.raises(ValueError, match="reads no camera"):
        observation_convention({"observation.state": PolicyFeature(FeatureType.STATE, (8,))})


def test_health_says_what_the_policy_needs_and_each_request_gets_its_speed(tempo_server):
    with urllib.request.urlopen(f"http://127.0.0.1:{tempo_server.port}/healthz", timeout=30) as r:
        model = json.loads(r.read())["model"]
    assert model["policy_type"] == "smolvla_tempo" and model["observation_convention"] == "lerobot_libero"
    assert model["state_keys"] == [["robot0_eef_pos", 3], ["robot0_eef_quat", 4], ["robot0_gripper_qpos", 2]]
    assert model["image_keys"] == ["agentview_rgb", "eye_in_hand_rgb"] and model["image_size"] == 32
    cameras = {"observation.images.image": "agentview_rgb", "observation.images.image2": "eye_in_hand_rgb"}
    assert model["cameras"] == cameras
    assert model["training_speeds"] == [0.5, 0.75, 1.0, 1.25, 1.5] and model["speed_range"] == [0.5, 1.5]
    assert (model["horizon"], model["action_dim"], model["state_dim"]) == (10, 7, 9)
    assert model["checkpoint"].startswith("tempo:") and len(model["checkpoint"]) == len("tempo:") + 16
    obs, _, _ = env_obs(1)
    with PolicyClient(tempo_server.url, timeout=60) as c:
        slow = c.infer(obs, INSTRUCTION, 0.5, seed=3)
        fast = c.infer(obs, INSTRUCTION, 1.5, seed=3)
        again = c.infer(obs, INSTRUCTION, 0.5, seed=3)
        assert slow.shape == (10, 7) and np.isfinite(slow).all()
        assert np.array_equal(slow, again)  # a seeded chunk is reproducible
        assert not np.allclose(slow, fast)  # the speed reaches the policy (text prefix)
        with pytest.raises(RemoteError, match=r"bad_request.*'speed'.*3.*\[0.5, 1.5\]"):
            c.infer(obs, INSTRUCTION, 3.0)
        assert c.infer(obs, INSTRUCTION, 1.0).shape == (10, 7)  # the connection stays usable


def test_a_clamping_checkpoint_serves_the_nearest_end_and_says_so(tmp_path):
    ckpt = write_tiny_checkpoint(tmp_path / "clamp", conditioning="modulation", out_of_range="clamp")
    srv = load_lerobot_server(ckpt, port=0).start()
    try:
        obs, _, _ = env_obs(2)
        with PolicyClient(srv.url, timeout=60) as c:
            answer = c.infer_full(obs, INSTRUCTION, 2.0, seed=1)
            at_end = c.infer_full(obs, INSTRUCTION, 1.5, seed=1)
        assert (answer["speed"], answer["requested_speed"], answer["clamped"]) == (1.5, 2.0, True)
        assert np.array_equal(answer["actions"], at_end["actions"]) and at_end["clamped"] is False
    finally:
        srv.stop()


def test_an_upstream_smolvla_checkpoint_is_served_at_1x_only(tmp_path):
    ckpt = write_tiny_checkpoint(tmp_path / "upstream", policy_type="smolvla")
    srv = load_lerobot_server(ckpt, port=0).start()
    try:
        obs, _, _ = env_obs(3)
        with PolicyClient(srv.url, timeout=60) as c:
            assert c.metadata["training_speeds"] == [1.0] and c.metadata["conditioning"] is None
            assert c.infer(obs, INSTRUCTION, 1.0).shape == (10, 7)
            with pytest.raises(RemoteError, match=r"bad_request.*'speed'.*1.25.*\[1, 1\]"):
                c.infer(obs, INSTRUCTION, 1.25)
    finally:
        srv.stop()
    model = load_lerobot_model(ckpt)
    with pytest.raises(ValueError, match=r"upstream smolvla policy has no speed input: 1x only"):
        model.sample_actions({}, speed=torch.tensor([2.0]))


def test_not_a_checkpoint_or_another_policy_type_is_one_line(tmp_path):
    with pytest.raises(ValueError, match=r"not a LeRobot checkpoint \(needs config.json and model.safetensors"):
        load_lerobot_model(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"type": "act"}))
    (tmp_path / "model.safetensors").write_bytes(b"")
    with pytest.raises(ValueError, match=r"policy type 'act' is not served; expected one of pi05_tempo"):
        load_lerobot_model(tmp_path)
    assert LeRobotChunkModel  # the class is public for in-process use


def test_the_serve_command_serves_a_lerobot_checkpoint(tempo_ckpt):
    exe = Path(sys.executable).parent / "tempovla"
    cmd = [str(exe), "serve", "--lerobot", str(tempo_ckpt), "--port", "0", "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    try:
        line = proc.stdout.readline()
        assert "listening on ws://127.0.0.1:" in line, line
        url = line.split("listening on ")[1].split()[0]
        obs, _, _ = env_obs(4)
        with PolicyClient(url, timeout=60) as c:
            assert c.metadata["policy_type"] == "smolvla_tempo"
            assert c.infer(obs, INSTRUCTION, 1.25).shape == (10, 7)
    finally:
        proc.terminate()
        assert proc.wait(30) == 0


def test_a_pi05_tempo_policy_in_tempovlas_convention_goes_through_the_same_adapter(pi05_kwargs):
    from lerobot_policy_tempo.configuration_pi05_tempo import PI05TempoConfig
    from lerobot_policy_tempo.modeling_pi05_tempo import PI05TempoPolicy
    from lerobot_policy_tempo.processor_pi05_tempo import make_pi05_tempo_pre_post_processors

    torch.manual_seed(0)
    policy = PI05TempoPolicy(PI05TempoConfig(conditioning="text", **pi05_kwargs))
    pre, post = make_pi05_tempo_pre_post_processors(policy.config, None)
    model = LeRobotChunkModel(policy, pre, post)
    assert model.convention == "tempovla" and model.state_keys is None
    assert model.config.image_keys == ("agentview_rgb",) and model.metadata("p", None)["state_dim"] == 9
    rng = np.random.default_rng(0)
    obs = {
        "state": rng.uniform(-1, 1, (2, 9)).astype(np.float32),
        "images/agentview_rgb": rng.integers(0, 256, (2, 32, 32, 3), dtype=np.uint8),
        "instruction": [INSTRUCTION, "pick up the butter"],
    }
    cam = model.observation(obs)["observation.images.agentview_rgb"]  # tempovla's cameras go in as rendered
    assert torch.equal(cam, torch.from_numpy(obs["images/agentview_rgb"]).permute(0, 3, 1, 2).float() / 255)
    noise = torch.randn(2, 10, 8, generator=torch.Generator().manual_seed(1))
    mixed = model.sample_actions(obs, speed=torch.tensor([0.5, 1.5]), num_steps=2, noise=noise)
    fast = model.sample_actions(obs, speed=torch.tensor([1.5, 1.5]), num_steps=2, noise=noise)
    assert mixed.shape == (2, 10, 7)
    torch.testing.assert_close(mixed[1], fast[1])  # a sample does not depend on its batch-mate's speed
    assert not torch.allclose(mixed[0], fast[0])  # its own speed moves it
    assert policy.config.num_inference_steps == 3  # the per-request step count is restored after the call
