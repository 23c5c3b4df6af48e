"""Shared fixtures: tiny random backbones built locally (nothing is downloaded), LIBERO-like episodes with cameras."""

import json
import os

import numpy as np
import pytest
import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # an incomplete local dataset must fail, not fall through to the hub
torch.set_num_threads(min(2, torch.get_num_threads()))

from lerobot.configs import FeatureType, PolicyFeature  # noqa: E402
from lerobot_policy_tempo.tiny import build_tiny_smolvlm, tiny_pi05, tiny_smolvla_kwargs  # noqa: E402

from tempovla.data import Episode  # noqa: E402

STATE_DIM, ACTION_DIM = 9, 7
INPUT_FEATURES = {
    "observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
    "observation.images.agentview_rgb": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
}
OUTPUT_FEATURES = {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}


@pytest.fixture(scope="session")
def smolvlm_dir(tmp_path_factory):
    return build_tiny_smolvlm(tmp_path_factory.mktemp("backbones") / "smolvlm")


@pytest.fixture(scope="session")
def smolvla_kwargs(smolvlm_dir):
    return {**tiny_smolvla_kwargs(smolvlm_dir), "input_features": INPUT_FEATURES, "output_features": OUTPUT_FEATURES}


@pytest.fixture()
def pi05_kwargs(tmp_path_factory):
    """pi0.5's tiny patches are active for the duration of the test (policies are built inside it)."""
    with tiny_pi05(tmp_path_factory.getbasetemp() / "paligemma_tokenizer") as kw:
        yield {**kw, "input_features": INPUT_FEATURES, "output_features": OUTPUT_FEATURES}


def libero_like_episodes(n=3, seed=0, image_size=32):
    """Reach-then-grasp episodes with a 7-dim LIBERO action (translation, rotation, gripper) and a camera."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        t = 30 + 7 * i
        actions = np.zeros((t, ACTION_DIM))
        actions[:, :3] = rng.uniform(0.2, 0.6, size=3) * np.linspace(1, 0.3, t)[:, None]
        actions[:, 3:6] = rng.normal(scale=0.05, size=(t, 3))
        actions[:, 6] = np.where(np.arange(t) < t // 2, -1.0, 1.0)
        actions = actions.astype(np.float32).astype(np.float64)
        obs = {
            "state": rng.normal(size=(t, STATE_DIM)).astype(np.float32),
            "agentview_rgb": rng.integers(0, 256, size=(t, image_size, image_size, 3), dtype=np.uint8),
        }
        attrs = {
            "language_instruction": ["pick up the milk and place it in the basket", "pick up the butter"][i % 2],
            "env_args": json.dumps({"env_kwargs": {"control_freq": 20, "suite": "libero_object", "task_index": i % 2}}),
            "suite": "libero_object",
            "task_index": i % 2,
        }
        out.append(Episode(f"demo_{i}", actions, obs, rng.normal(size=(t, 13)), attrs))
    return out


@pytest.fixture(scope="session")
def exported(tmp_path_factory):
    """(root, episodes): a LeRobot v3 dataset written by tempovla's core exporter."""
    from tempovla.data.lerobot import export_lerobot

    eps = libero_like_episodes()
    root = export_lerobot(eps, tmp_path_factory.mktemp("datasets") / "libero_like", "tempovla/libero_like")
    return root, eps


def batch_for(policy_inputs, n=2, seed=0, speed=None, pad_from=None):
    """A raw (unprocessed) batch: state, camera in [0, 1], actions, task strings, optional speed and padding."""
    g = torch.Generator().manual_seed(seed)
    batch = {
        "observation.state": torch.randn(n, STATE_DIM, generator=g),
        "observation.images.agentview_rgb": torch.rand(n, 3, 32, 32, generator=g),
        "action": torch.randn(n, 10, ACTION_DIM, generator=g),
        "action_is_pad": torch.zeros(n, 10, dtype=torch.bool),
        "task": ["pick up the milk and place it in the basket", "pick up the butter"][:n],
    }
    if pad_from is not None:
        batch["action_is_pad"][:, pad_from:] = True
    if speed is not None:
        batch["observation.speed"] = torch.full((n, 1), float(speed))
    return batch
