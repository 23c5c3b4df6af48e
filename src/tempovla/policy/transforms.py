"""The policy's input convention, written once: small ``(dict) -> dict`` transforms (numpy only, no torch).

A policy input is a plain dict::

    state               (S,) or (B, S) float     the robot state (raw, the policy normalizes it)
    instruction         str or B strings         the task's language instruction
    images/<camera>     (H, W, 3) or (B, H, W, 3) uint8, one per camera the policy was trained with
    speed               () or (B,) float         training samples only; at inference speed is a keyword

Where the data comes from, a camera is named by its own key (``agentview_rgb`` in a simulator observation, in a
demonstration's ``obs``); in a policy input it is ``images/<camera>`` (:func:`image_key`). The training dataset, the
evaluator's chunk policies, the policy server and the model itself build and read inputs through the names and
transforms here (openpi's ``DataTransformFn`` pattern: each transform a frozen dataclass, a :class:`Compose` calls
them in order). The wire format of ``tempovla serve`` (docs/serve.md) carries the same keys.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

STATE = "state"
INSTRUCTION = "instruction"
SPEED = "speed"
IMAGE_PREFIX = "images/"


def image_key(camera: str) -> str:
    """The policy-input key of a camera: ``images/<camera>``."""
    return f"{IMAGE_PREFIX}{camera}"


def camera_images(inputs: Mapping[str, Any], cameras: Sequence[str], *, strict: bool = True) -> dict[str, Any]:
    """``{camera: image}`` of a policy input's cameras (the model's view of them). ``strict``: a missing camera is a
    one-line ``ValueError`` naming it; otherwise the cameras the input carries."""
    if strict:
        missing = [c for c in cameras if image_key(c) not in inputs]
        if missing:
            raise ValueError(f"the policy input has no {image_key(missing[0])!r} (keys: {', '.join(sorted(inputs))})")
    return {c: inputs[image_key(c)] for c in cameras if image_key(c) in inputs}


class DataTransform(Protocol):
    """One step of an input pipeline: a dict in, a new dict out (the input is never changed in place)."""

    def __call__(self, data: Mapping[str, Any]) -> dict[str, Any]: ...


@dataclass(frozen=True)
class Compose:
    """The transforms in order, as one transform."""

    transforms: tuple[DataTransform, ...]

    def __call__(self, data: Mapping[str, Any]) -> dict[str, Any]:
        out = dict(data)
        for transform in self.transforms:
            out = transform(out)
        return out


def compose_state(data: Mapping[str, Any], keys: Sequence[str], where: str = "the observation") -> np.ndarray:
    """The state vector composed of ``data[k]`` for ``k`` in ``keys``, each flattened on its last axes and
    concatenated in order, float32: ``(S,)`` of one observation or ``(T, S)`` of a demo's ``(T, ...)`` arrays
    (``where`` says which, e.g. ``"episode 'demo_0'"``). A missing key is a one-line ``ValueError`` naming it and
    the keys there are."""
    missing = [k for k in keys if k not in data]
    if missing:
        raise ValueError(f"{where} has no state key {missing[0]!r}; available keys: {', '.join(sorted(data))}")
    parts = [np.asarray(data[k], dtype=np.float32) for k in keys]
    if parts and parts[0].ndim >= 2:  # (T, ...) arrays of a demo
        return np.concatenate([p.reshape(len(p), -1) for p in parts], axis=1)
    return np.concatenate([p.reshape(-1) for p in parts])


@dataclass(frozen=True)
class ComposeState:
    """Sets ``state`` from observation keys (a policy trained on LIBERO's ``ee_pos``, ``ee_ori``, ``gripper_states``
    or LeRobot's ``observation.state``), concatenated in order; no keys leaves the observation's own ``state``."""

    keys: tuple[str, ...] = ()

    def __call__(self, data: Mapping[str, Any]) -> dict[str, Any]:
        if not self.keys or self.keys == (STATE,):
            return dict(data)
        return {**data, STATE: compose_state(data, self.keys)}


@dataclass(frozen=True)
class CameraImages:
    """Renames each camera ``<camera>`` to ``images/<camera>``; a missing camera is a one-line ``ValueError`` naming
    it (an image policy never runs on a silently missing view)."""

    cameras: tuple[str, ...]

    def __call__(self, data: Mapping[str, Any]) -> dict[str, Any]:
        out = {k: v for k, v in data.items() if k not in self.cameras}
        for camera in self.cameras:
            if camera not in data:
                raise ValueError(f"the observation has no camera {camera!r} (keys: {', '.join(sorted(data))})")
            out[image_key(camera)] = data[camera]
        return out


@dataclass(frozen=True)
class WithInstruction:
    """Sets the language instruction."""

    instruction: str

    def __call__(self, data: Mapping[str, Any]) -> dict[str, Any]:
        return {**data, INSTRUCTION: self.instruction}


@dataclass(frozen=True)
class PolicyInputs:
    """Keeps what a policy reads (state, instruction, ``images/*``, speed) and drops the rest: a simulator
    observation's object poses and other cameras never reach the model (nor, for a served policy, the wire)."""

    def __call__(self, data: Mapping[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in data.items() if k in (STATE, INSTRUCTION, SPEED) or k.startswith(IMAGE_PREFIX)}


def observation_inputs(cameras: Sequence[str], instruction: str, state_keys: Sequence[str] = ()) -> Compose:
    """A robot's or simulator's observation (cameras under their own keys, the state under ``state`` or composed of
    ``state_keys``) -> the policy input of one step."""
    return Compose(
        (ComposeState(tuple(state_keys)), CameraImages(tuple(cameras)), WithInstruction(instruction), PolicyInputs())
    )


def stack_inputs(items: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Single-sample policy inputs -> one batched input: arrays stacked on a new first axis, instructions listed.

    Every item must have the same keys (a batch of mixed cameras is an error naming the first odd key)."""
    if not items:
        raise ValueError("no inputs to stack")
    keys = list(items[0])
    for item in items[1:]:
        odd = sorted(set(item) ^ set(keys))
        if odd:
            raise ValueError(f"inputs of one batch differ in key {odd[0]!r}")
    return {k: [it[k] for it in items] if k == INSTRUCTION else np.stack([it[k] for it in items]) for k in keys}


#: The action columns an action origin applies to: the position of the hand (a layout's ``abs_position`` part there).
ORIGIN_COLUMNS = slice(0, 3)


def add_action_origin(chunk: np.ndarray, obs: Mapping[str, Any], origin_key: str) -> np.ndarray:
    """A chunk predicted relative to the hand's position (``ModelConfig.action_origin``) in the world frame: the
    observation's ``origin_key`` (3,) added to the position columns of every action, a copy. An empty key returns
    the chunk as it is.

    Raises:
        ValueError: the observation has no ``origin_key``, or it is not a 3-vector.
    """
    if not origin_key:
        return chunk
    if origin_key not in obs:
        raise ValueError(
            f"this policy predicts targets relative to obs[{origin_key!r}], which the observation lacks; "
            f"keys: {', '.join(sorted(obs))}"
        )
    origin = np.asarray(obs[origin_key], dtype=np.float64).reshape(-1)
    if origin.shape != (3,):
        raise ValueError(f"obs[{origin_key!r}] must be a 3-vector (the hand's position), got shape {origin.shape}")
    out = np.array(chunk, copy=True)
    out[..., ORIGIN_COLUMNS] += origin.astype(out.dtype)
    return out
