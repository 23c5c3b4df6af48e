"""The three namings of a LIBERO observation, as pure numpy functions of robosuite's raw observation dict.

* ``tempovla``: what ``tempovla generate`` records and the simulator gives by default: the flat ``state`` vector (see
  :class:`tempovla.sim.env.LiberoEnv`) and the cameras ``agentview_rgb`` / ``eye_in_hand_rgb`` upright (robosuite's
  render flipped vertically once).
* ``libero``: the keys of LIBERO's released demonstration files (``<TASK>_demo.hdf5``, written by LIBERO's
  ``scripts/create_dataset.py``): ``ee_pos`` (3), ``ee_ori`` (3, axis-angle of ``robot0_eef_quat``), ``ee_states``
  (their concatenation), ``gripper_states`` (2), ``joint_states`` (7) and the cameras ``agentview_rgb`` /
  ``eye_in_hand_rgb`` exactly as robosuite renders them offscreen (its default ``opengl`` image convention, which the
  files record as ``macros_image_convention``: upside down). Per demo the files also hold ``robot_states`` (9):
  gripper qpos, eef position, eef quaternion (LIBERO's ``get_robot_state_vector``).
* ``lerobot``: LeRobot's LIBERO datasets and ``lerobot-eval --env.type=libero``: ``observation.state`` (8, float32:
  eef position, axis-angle, gripper qpos) and ``observation.images.image`` (agentview) / ``observation.images.image2``
  (wrist), the render rotated 180 degrees (flipped on H and W, as LeRobot's ``LiberoProcessorStep`` and openvla's
  regenerated data do).

The simulator's raw keys (``robot0_eef_pos``, object poses, ...) are kept under every naming: the rollout, the
schedulers and the controller read them; a policy reads only its own keys.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from tempovla.common import unknown_choice

OBS_NAMES = ("tempovla", "libero", "lerobot")
#: robosuite's raw camera keys -> the camera key of each naming.
RAW_CAMERAS = ("agentview_image", "robot0_eye_in_hand_image")
CAMERAS = {
    "tempovla": ("agentview_rgb", "eye_in_hand_rgb"),
    "libero": ("agentview_rgb", "eye_in_hand_rgb"),
    "lerobot": ("observation.images.image", "observation.images.image2"),
}
#: The upright agent-view camera that every naming also carries when cameras are rendered: what watches the scene
#: beside the policy (the VLM scheduler, episode videos) sees the same picture whatever naming the policy reads
#: (``agentview_rgb`` is upright under ``tempovla`` and upside down under ``libero``).
SCENE_VIEW = "view/agentview"
#: The released files' camera resolution (LIBERO's create_dataset.py renders 128x128).
LIBERO_CAMERA_SIZE = 128
#: The state a policy trained on each naming composes by default, in order.
DEFAULT_STATE_KEYS = {
    "tempovla": ("state",),
    "libero": ("ee_pos", "ee_ori", "gripper_states"),
    "lerobot": ("observation.state",),
}
LEROBOT_STATE = "observation.state"
#: The robot's own state under each naming (proprioception: what a real robot reads of itself). A policy whose state
#: reads anything else (object poses, the goal's slots or progress, the flat ``state`` of the simulator) is
#: privileged: a testbed, not a policy a robot could run.
PROPRIOCEPTION = {
    "tempovla": ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "robot0_joint_pos"),
    "libero": ("ee_pos", "ee_ori", "ee_states", "gripper_states", "joint_states"),
    "lerobot": (LEROBOT_STATE,),
}
#: Widths of the state keys of the released and LeRobot namings (a served policy announces its state keys with them).
KEY_WIDTHS = {
    "ee_pos": 3,
    "ee_ori": 3,
    "ee_states": 6,
    "gripper_states": 2,
    "joint_states": 7,
    LEROBOT_STATE: 8,
    "robot0_eef_pos": 3,
    "robot0_eef_quat": 4,
    "robot0_gripper_qpos": 2,
}


def check_obs_names(name: str) -> str:
    """``name`` if it is one of :data:`OBS_NAMES`, else a one-line ``ValueError`` listing them."""
    if name not in OBS_NAMES:
        raise unknown_choice(name, OBS_NAMES, "observation naming")
    return name


def quat2axisangle(quat: np.ndarray) -> np.ndarray:
    """robosuite's ``transform_utils.quat2axisangle`` (x, y, z, w -> axis * angle), bit for bit, without its side
    effect: robosuite clips ``quat[3]`` in place, this leaves the input alone."""
    q = np.array(quat, dtype=np.float64)
    q[3] = min(max(q[3], -1.0), 1.0)
    den = np.sqrt(1.0 - q[3] * q[3])
    if math.isclose(den, 0.0):
        return np.zeros(3)
    return (q[:3] * 2.0 * math.acos(q[3])) / den


def flip_vertical(image: np.ndarray) -> np.ndarray:
    """Upside down on the ``H`` axis of ``(..., H, W, C)``: tempovla's upright camera <-> robosuite's raw render."""
    return np.ascontiguousarray(np.asarray(image)[..., ::-1, :, :])


def rotate_180(image: np.ndarray) -> np.ndarray:
    """Flipped on ``H`` and ``W`` of ``(..., H, W, C)``: robosuite's raw render <-> LeRobot's LIBERO orientation."""
    return np.ascontiguousarray(np.asarray(image)[..., ::-1, ::-1, :])


def axisangle(quats: np.ndarray) -> np.ndarray:
    """:func:`quat2axisangle` of one ``(4,)`` quaternion or of every row of ``(T, 4)``, row by row (bit for bit)."""
    q = np.asarray(quats, dtype=np.float64)
    if q.ndim == 1:
        return quat2axisangle(q)
    return np.stack([quat2axisangle(row) for row in q.reshape(-1, 4)]).reshape(*q.shape[:-1], 3)


def libero_obs(raw: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The released-file keys of one raw observation, or of a demo's ``(T, ...)`` arrays (``robot0_joint_pos`` and
    the cameras only when present)."""
    pos = np.asarray(raw["robot0_eef_pos"], dtype=np.float64)
    ori = axisangle(raw["robot0_eef_quat"])
    out = {
        "ee_pos": pos,
        "ee_ori": ori,
        "ee_states": np.concatenate([pos, ori], axis=-1),
        "gripper_states": np.asarray(raw["robot0_gripper_qpos"], dtype=np.float64),
    }
    if "robot0_joint_pos" in raw:
        out["joint_states"] = np.asarray(raw["robot0_joint_pos"], dtype=np.float64)
    for raw_key, key in zip(RAW_CAMERAS, CAMERAS["libero"], strict=True):
        if raw_key in raw:
            out[key] = np.ascontiguousarray(raw[raw_key]).astype(np.uint8)
    return out


def robot_states(raw: Mapping[str, Any]) -> np.ndarray:
    """LIBERO's per-step ``robot_states`` (9): gripper qpos, eef position, eef quaternion (any leading axes)."""
    keys = ("robot0_gripper_qpos", "robot0_eef_pos", "robot0_eef_quat")
    return np.concatenate([np.asarray(raw[k], dtype=np.float64) for k in keys], axis=-1)


def lerobot_state(raw: Mapping[str, Any]) -> np.ndarray:
    """LeRobot's LIBERO ``observation.state`` ``(8,)`` (or ``(T, 8)``) float32: eef position, axis-angle, gripper
    qpos."""
    parts = [raw["robot0_eef_pos"], axisangle(raw["robot0_eef_quat"]), raw["robot0_gripper_qpos"]]
    return np.concatenate([np.asarray(p, dtype=np.float64) for p in parts], axis=-1).astype(np.float32)


def lerobot_obs(raw: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """LeRobot's LIBERO keys of one raw observation or of a demo's ``(T, ...)`` arrays (cameras when present)."""
    out = {LEROBOT_STATE: lerobot_state(raw)}
    for raw_key, key in zip(RAW_CAMERAS, CAMERAS["lerobot"], strict=True):
        if raw_key in raw:
            out[key] = rotate_180(raw[raw_key]).astype(np.uint8)
    return out


def tempovla_cameras(raw: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """tempovla's upright cameras of one raw observation (those present)."""
    return {
        key: flip_vertical(raw[raw_key]).astype(np.uint8)
        for raw_key, key in zip(RAW_CAMERAS, CAMERAS["tempovla"], strict=True)
        if raw_key in raw
    }


def raw_from_tempovla(obs: Mapping[str, Any]) -> dict[str, Any]:
    """The raw robosuite keys a tempovla-named observation (or a demo's ``obs`` arrays, any leading axes) carries,
    cameras turned back into robosuite's render: what :func:`libero_obs` / :func:`lerobot_obs` take."""
    keys = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "robot0_joint_pos")
    raw = {k: obs[k] for k in keys if k in obs}
    for raw_key, key in zip(RAW_CAMERAS, CAMERAS["tempovla"], strict=True):
        if key in obs:
            raw[raw_key] = flip_vertical(obs[key])
    return raw


def policy_inputs(cameras: Sequence[str], state_keys: Sequence[str], naming: str = "tempovla") -> dict[str, Any]:
    """What a policy reads, for every result it appears in: ``{"cameras", "state_keys", "privileged"}``.

    ``state_keys`` empty means the naming's default state (:data:`DEFAULT_STATE_KEYS`: under ``tempovla`` the flat
    ``state``, which lists every object's pose). ``privileged`` is True where any state key is not the robot's own
    (:data:`PROPRIOCEPTION`).
    """
    keys = tuple(state_keys) or DEFAULT_STATE_KEYS[check_obs_names(naming)]
    own = set(PROPRIOCEPTION[naming])
    return {"cameras": list(cameras), "state_keys": list(keys), "privileged": any(k not in own for k in keys)}


def inputs_text(inputs: Mapping[str, Any]) -> str:
    """A short label of :func:`policy_inputs` for a table: ``2 cameras + proprio`` or ``sim state (privileged)``."""
    n = len(inputs["cameras"])
    parts = [f"{n} camera{'s' if n != 1 else ''}"] if n else []
    parts.append("sim state (privileged)" if inputs["privileged"] else "proprio")
    return " + ".join(parts)
