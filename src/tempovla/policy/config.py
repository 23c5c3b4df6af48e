"""Frozen, validated configurations of the speed-conditioned policy and its training, with named presets.

Nothing here imports torch: the CLI builds these before the heavy stack is loaded, and a bad value fails in
``__post_init__`` with a one-line message naming it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from tempovla.common import check_speed, parse_speeds, unknown_choice

#: The three ways the speed enters the policy (TempoVLA Section 3.3).
CONDITIONINGS = ("text", "modulation", "soft_prompt")
#: What a requested speed outside the training range gets, under every conditioning scheme: refused, or clamped to
#: the nearest end (and reported). :func:`resolve_speed` is the one rule.
OUT_OF_RANGE = ("error", "clamp")
#: Relative slack at both ends of the training range, so a float round-off of an end speed is not "outside".
SPEED_TOLERANCE = 1e-6
TIME_SAMPLINGS = ("beta", "uniform")
#: The camera encoders (:mod:`tempovla.policy.vision`).
IMAGE_ENCODERS = ("cnn", "resnet")
#: Bumped whenever the checkpoint layout changes; a checkpoint of another version is refused.
CHECKPOINT_VERSION = 1


def resolve_speed(speed: float, speed_range: tuple[float, float] | list[float], out_of_range: str = "error") -> float:
    """The speed a policy runs at when ``speed`` is requested: the one range rule of every conditioning scheme.

    Inside ``[lo, hi]`` (the training speeds' range, with :data:`SPEED_TOLERANCE` of slack) the speed is used as
    given; outside it, ``out_of_range="error"`` raises and ``"clamp"`` returns the nearest end. ``sample_actions`` and
    ``tempovla serve`` both call this, so a local and a served policy answer a speed alike.

    Raises:
        ValueError: ``speed`` is not a finite number > 0, or outside the range under ``"error"`` (the message names
            the speed and the range).
    """
    if out_of_range not in OUT_OF_RANGE:
        raise unknown_choice(out_of_range, OUT_OF_RANGE, "out_of_range policy")
    s = check_speed(speed)
    lo, hi = float(speed_range[0]), float(speed_range[1])
    if lo * (1 - SPEED_TOLERANCE) <= s <= hi * (1 + SPEED_TOLERANCE):
        return s
    if out_of_range == "error":
        raise ValueError(
            f"speed {s:g} is outside the policy's training range [{lo:g}, {hi:g}] (a run trained with "
            "--out-of-range clamp uses the nearest end instead)"
        )
    return lo if s < lo else hi


@dataclass(frozen=True)
class ModelConfig:
    """The compact flow-matching VLA.

    Args:
        state_dim: width of the state vector (``obs/state`` or the simulator states); 0 = not yet known (filled in from
            the data by ``train``).
        action_dim: width of an action (7 for LIBERO).
        horizon: H, actions per predicted chunk.
        d_model: token width of the prefix encoder and the action expert.
        num_heads: attention heads.
        prefix_layers: transformer layers over the prefix (state, images, soft prompt, language).
        expert_layers: adaRMSNorm transformer layers of the action expert.
        mlp_ratio: hidden width of each MLP, as a multiple of ``d_model``.
        state_tokens: tokens the state vector is projected to.
        text_dim: width of the frozen text encoder's token features (384 for all-MiniLM-L6-v2).
        max_text_tokens: language tokens kept (the prompt is truncated beyond, padding is masked).
        image_keys: observation keys of uint8 ``(H, W, 3)`` camera images; empty = a state-only policy.
        image_size: the side of the square camera images it was trained on (filled in by ``train`` from the data):
            ``tempovla eval`` renders the simulator's cameras at that size; 0 = no images, or a run from before it
            was recorded (eval then renders LIBERO's 128).
        image_encoder: the camera encoder, one of :data:`IMAGE_ENCODERS` (``cnn``: four
            strided convolutions; ``resnet``: a GroupNorm ResNet with spatial-softmax keypoints).
        encoder_size: the side the ``resnet`` encoder sees, the camera area-downsampled to it (0: the camera's own).
        image_shift: DrQ's random shift in training, in pixels at the encoder's resolution (0: none).
        state_keys: the observation keys the state input is composed of, concatenated in this order (filled in by
            ``train`` from the data); empty = the observation's own ``state``.
        obs_names: the naming of the observation the policy was trained on (:mod:`tempovla.data.obs_names`:
            ``tempovla``, ``libero`` or ``lerobot``; filled in by ``train`` from the data): ``tempovla eval`` builds
            its simulator to emit that naming.
        conditioning: one of :data:`CONDITIONINGS`.
        speed_anchors: the training speeds; the soft-prompt bank has one anchor per speed, and their range
            ``[min, max]`` is the range of speeds the policy accepts (:attr:`speed_range`).
        soft_prompt_tokens: P, tokens per anchor (paper default 8).
        out_of_range: a requested speed outside :attr:`speed_range`, under every scheme: ``"error"`` (refused) or
            ``"clamp"`` (the nearest end is used, logged and, by the server, reported); see :func:`resolve_speed`.
        mod_hidden: hidden width of phi_mod.
        time_sampling: flow time distribution in training, ``"beta"`` (pi0's, emphasising noisy times) or ``"uniform"``.
        num_inference_steps: default Euler steps of :meth:`sample_actions`.
        history_lag: observation history, in executed steps: the policy also sees the state of ``history_lag``
            steps ago, concatenated after the current one (:attr:`state_input_dim`); in training, the re-timed
            demonstration's state that many re-timed steps back, so that at speed s it lies about ``lag * s``
            source frames back, as it does when the policy runs at s. 0 = none (the current state only).
        action_origin: an observation key of the hand's position (``robot0_eef_pos``) for a policy of absolute
            targets: the first three action columns (the layout's ``abs_position``) are predicted relative to that
            position at the chunk's first frame and put back in the world frame at run time
            (:func:`tempovla.policy.transforms.add_action_origin`); a chunk's offsets span centimetres where the
            world positions span the workspace, so the same regression error is a smaller error of the hand.
            Empty = the actions as the layout gives them.
    """

    state_dim: int = 0
    action_dim: int = 7
    horizon: int = 10
    d_model: int = 128
    num_heads: int = 4
    prefix_layers: int = 2
    expert_layers: int = 2
    mlp_ratio: int = 4
    state_tokens: int = 2
    text_dim: int = 384
    max_text_tokens: int = 32
    image_keys: tuple[str, ...] = ()
    image_size: int = 0
    image_encoder: str = "cnn"
    encoder_size: int = 0
    image_shift: int = 0
    state_keys: tuple[str, ...] = ()
    obs_names: str = "tempovla"
    conditioning: str = "text"
    speed_anchors: tuple[float, ...] = (1.0,)
    soft_prompt_tokens: int = 8
    out_of_range: str = "error"
    mod_hidden: int = 128
    time_sampling: str = "beta"
    num_inference_steps: int = 10
    history_lag: int = 0
    action_origin: str = ""

    def __post_init__(self) -> None:
        if self.conditioning not in CONDITIONINGS:
            raise unknown_choice(self.conditioning, CONDITIONINGS, "conditioning")
        if self.out_of_range not in OUT_OF_RANGE:
            raise unknown_choice(self.out_of_range, OUT_OF_RANGE, "out_of_range policy")
        if self.time_sampling not in TIME_SAMPLINGS:
            raise unknown_choice(self.time_sampling, TIME_SAMPLINGS, "time sampling")
        for name in (
            "action_dim",
            "horizon",
            "d_model",
            "num_heads",
            "mlp_ratio",
            "state_tokens",
            "text_dim",
            "max_text_tokens",
            "soft_prompt_tokens",
            "mod_hidden",
            "num_inference_steps",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.image_encoder not in IMAGE_ENCODERS:
            raise unknown_choice(self.image_encoder, IMAGE_ENCODERS, "image encoder")
        for name in (
            "state_dim",
            "image_size",
            "encoder_size",
            "image_shift",
            "prefix_layers",
            "expert_layers",
            "history_lag",
        ):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.d_model % self.num_heads:
            raise ValueError(f"d_model {self.d_model} is not divisible by num_heads {self.num_heads}")
        object.__setattr__(self, "speed_anchors", tuple(sorted(parse_speeds(self.speed_anchors))))
        object.__setattr__(self, "image_keys", tuple(self.image_keys))
        object.__setattr__(self, "state_keys", tuple(self.state_keys))
        from tempovla.data.obs_names import check_obs_names  # numpy: not at import time (a fast --help)

        check_obs_names(self.obs_names)

    @property
    def state_input_dim(self) -> int:
        """Width of the state input: the state, and with :attr:`history_lag` the past state after it."""
        return self.state_dim * (2 if self.history_lag else 1)

    @property
    def speed_range(self) -> tuple[float, float]:
        """``(min, max)`` of the training speeds: the speeds :meth:`TempoPolicy.sample_actions` accepts as given."""
        return min(self.speed_anchors), max(self.speed_anchors)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        return _from_dict(cls, d)


@dataclass(frozen=True)
class TrainConfig:
    """Training with online VSTA (the paper's Table 4 recipe, scaled to a CPU).

    Args:
        data: an HDF5 file or a directory of them.
        speeds: the training speed set; ``(1.0,)`` is the single-speed baseline.
        steps: total optimizer steps (the LR schedule spans them).
        batch_size: global batch (split evenly across DDP ranks).
        lr: peak learning rate after warm-up.
        min_lr: learning rate at the end of the cosine decay.
        warmup_steps: linear warm-up from 0 to ``lr``.
        weight_decay: AdamW weight decay (matrices only; norms, biases and embeddings are not decayed).
        grad_clip: max global gradient norm.
        seed: seeds the model's initialization and, with the sample index, every re-timing draw.
        num_workers: DataLoader worker processes (results do not depend on it).
        layout: action layout preset of the data.
        retime_mode: ``"exact"`` or ``"paper"`` (Algorithm 1 as written).
        state_key: observation key of the state vector; the simulator ``states`` are used when the key is absent.
        state_keys: observation keys the state vector is composed of, concatenated in this order (LIBERO's released
            files: ``("ee_pos", "ee_ori", "gripper_states")``); give this or a non-default ``state_key``, not both.
            Empty: ``state_key``, or for data in LIBERO's or LeRobot's naming their own state
            (:data:`tempovla.data.obs_names.DEFAULT_STATE_KEYS`).
        instruction: used when an episode carries no ``language_instruction`` attribute.
        holdout: the last ``holdout`` episodes are left out of training (for the held-out speed evaluation).
        ema_decay: decay of an exponential moving average of the weights, which then is the saved policy
            (``0`` = none, the policy is the last weights; 0.999 is usual).
        log_every: steps between log lines.
        save_every: steps between checkpoints (0 = only at the end).
    """

    data: str = ""
    speeds: tuple[float, ...] = (0.5, 0.75, 1.0, 1.25, 1.5)
    steps: int = 2000
    batch_size: int = 64
    lr: float = 1e-3
    min_lr: float = 1e-5
    warmup_steps: int = 100
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    seed: int = 0
    num_workers: int = 0
    layout: str = "libero"
    retime_mode: str = "exact"
    state_key: str = "state"
    state_keys: tuple[str, ...] = ()
    instruction: str = "perform the task"
    holdout: int = 0
    ema_decay: float = 0.0
    log_every: int = 10
    save_every: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "speeds", tuple(sorted(parse_speeds(self.speeds))))
        for name in ("steps", "batch_size", "log_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("warmup_steps", "num_workers", "holdout", "save_every", "seed"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("lr", "grad_clip"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {getattr(self, name)!r}")
        for name in ("min_lr", "weight_decay"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {getattr(self, name)!r}")
        if not 0.0 <= float(self.ema_decay) < 1.0:
            raise ValueError(f"ema_decay must be in [0, 1), got {self.ema_decay!r}")
        if self.min_lr > self.lr:
            raise ValueError(f"min_lr {self.min_lr} is above lr {self.lr}")
        object.__setattr__(self, "state_keys", tuple(self.state_keys))
        if self.state_keys and self.state_key != "state":
            raise ValueError(
                f"state_key {self.state_key!r} and state_keys {','.join(self.state_keys)} are both given; give one"
            )
        if any(not k for k in self.state_keys) or len(set(self.state_keys)) != len(self.state_keys):
            raise ValueError(f"state_keys {','.join(self.state_keys)!r} has an empty or repeated key")
        if self.retime_mode not in ("exact", "paper"):
            raise unknown_choice(self.retime_mode, ("exact", "paper"), "re-timing mode")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        return _from_dict(cls, d)


def _from_dict(cls: type, d: dict[str, Any]) -> Any:
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(names))
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field {unknown[0]!r}")
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
    return cls(**kwargs)


@dataclass(frozen=True)
class Preset:
    """A named starting point: a model shape and a training recipe (overridden field by field from the CLI)."""

    description: str
    model: dict[str, Any] = field(default_factory=dict)
    train: dict[str, Any] = field(default_factory=dict)


PRESETS: dict[str, Preset] = {
    # Seconds on a CPU: what the tests and the fast speed-evidence runs use.
    "tiny": Preset(
        "tests and quick checks",
        dict(d_model=64, num_heads=4, prefix_layers=1, expert_layers=2, mod_hidden=64),
        dict(steps=300, batch_size=32, lr=2e-3, warmup_steps=20, min_lr=2e-5),
    ),
    # The default: minutes on 2 cores, >= 200 samples/s at batch 64.
    "small": Preset("CPU training (the default)", {}, {}),
    # Cameras and proprioception (tempovla train --preset vision --image-keys ... --state-keys robot0_...): the
    # GroupNorm ResNet with spatial-softmax keypoints on both cameras, area-downsampled 128 -> 64, random shift 4 px;
    # tiny's transformer, so that the encoder gets the CPU (125 samples per CPU-second against 86 with small's).
    "vision": Preset(
        "a policy on pixels and proprioception (CPU)",
        dict(
            d_model=64,
            num_heads=4,
            prefix_layers=1,
            expert_layers=2,
            mod_hidden=64,
            image_encoder="resnet",
            encoder_size=64,
            image_shift=4,
        ),
        dict(steps=4000, batch_size=64),
    ),
    # The paper's LIBERO recipe (Table 4): batch 512, 30k iterations, 1k warm-up, lr 5e-5 -> 5e-7. Needs accelerators.
    "paper": Preset(
        "TempoVLA Table 4 recipe",
        dict(d_model=256, num_heads=8, prefix_layers=4, expert_layers=4),
        dict(steps=30_000, batch_size=512, lr=5e-5, min_lr=5e-7, warmup_steps=1000, save_every=1000),
    ),
}


def preset(name: str) -> Preset:
    """The named preset, or a ``ValueError`` with a "did you mean"."""
    try:
        return PRESETS[name]
    except KeyError:
        raise unknown_choice(name, tuple(PRESETS), "preset") from None
