"""Test support: demonstrations in the layouts others release, made from our own episodes (nothing is downloaded).

* LIBERO's released HDF5 layout: :func:`tempovla.data.libero_release.write_libero_release` (a real export,
  ``tempovla export --format libero``).
* LeRobot's LIBERO v3 datasets (HuggingFaceVLA/libero and the like): :func:`write_lerobot_libero` below, our exporter
  in LeRobot's LIBERO naming with our sidecar removed and no simulator states, so the reader meets a dataset as
  LeRobot itself writes it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tempovla.data import Episode
from tempovla.data.obs_names import RAW_CAMERAS, lerobot_state, raw_from_tempovla, rotate_180


def tempovla_episodes(n: int = 2, t: int = 12, *, images: bool = True, seed: int = 0) -> list[Episode]:
    """Small synthetic episodes as ``tempovla generate`` records them (raw robot keys, upright cameras, states)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        quat = rng.normal(size=(t, 4))
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        obs = {
            "robot0_eef_pos": rng.normal(size=(t, 3)),
            "robot0_eef_quat": quat,
            "robot0_gripper_qpos": rng.normal(size=(t, 2)) * 0.04,
            "state": rng.normal(size=(t, 9)).astype(np.float32),
        }
        if images:
            obs["agentview_rgb"] = rng.integers(0, 256, size=(t, 8, 6, 3), dtype=np.uint8)
            obs["eye_in_hand_rgb"] = rng.integers(0, 256, size=(t, 8, 6, 3), dtype=np.uint8)
        attrs = {
            "language_instruction": "pick up the soup",
            "task_name": "pick_up_the_soup",
            "env_args": {"env_name": "pick_up_the_soup", "env_kwargs": {"bddl_file_name": "libero_object/x.bddl"}},
        }
        actions = np.clip(rng.normal(size=(t, 7)) * 0.3, -1, 1)
        out.append(Episode(f"demo_{i}", actions, obs, rng.normal(size=(t, 20)), attrs))
    return out


def lerobot_libero_episodes(episodes: Sequence[Episode]) -> list[Episode]:
    """Episodes in LeRobot's LIBERO naming (``state`` 8 = eef pos, axis-angle, gripper; ``image`` / ``image2``
    rotated 180 degrees from robosuite's render), without simulator states (LeRobot's datasets carry none)."""
    out = []
    for ep in episodes:
        raw = raw_from_tempovla(ep.obs)
        obs = {"state": lerobot_state(raw)}
        for raw_key, key in zip(RAW_CAMERAS, ("image", "image2"), strict=True):
            if raw_key in raw:
                obs[key] = rotate_180(raw[raw_key])
        attrs = {"language_instruction": ep.attrs.get("language_instruction", "")}
        out.append(Episode(ep.name, np.asarray(ep.actions, np.float32).astype(np.float64), obs, None, attrs))
    return out


def write_lerobot_libero(episodes: Sequence[Episode], out: Path) -> Path:
    """A LeRobot LIBERO v3 dataset of ``episodes`` (tempovla-named) at ``out``, as LeRobot writes it: no sidecar."""
    from tempovla.data.lerobot import SIDECAR, export_lerobot

    root = export_lerobot(lerobot_libero_episodes(episodes), out, "test/libero", fps=20)
    (root / SIDECAR).unlink()
    return root
