"""What ``pi05_tempo`` and ``smolvla_tempo`` share: the speed options, the speed of a batch, the prompt step.

The conditioning modules themselves are tempovla's (``tempovla.policy.conditioning``: ``TextPrefix``,
``SpeedModulation``, ``SoftPromptBank``); this module only wires them into LeRobot's config, batch and processor
conventions. A speed travels as ``observation.speed`` because LeRobot's batch-to-transition conversion keeps only
``observation.*``, ``*_is_pad``, ``task`` and the indices: a key named ``speed`` would vanish before the policy.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import EnvTransition, ProcessorStep, ProcessorStepRegistry, TransitionKey

from tempovla.common import check_speed, format_speed, parse_speeds, unknown_choice
from tempovla.policy.conditioning import TextPrefix
from tempovla.policy.config import CONDITIONINGS, OUT_OF_RANGE
from tempovla.retime import MODES, ActionLayout

#: The batch / observation key of the commanded speed.
OBS_SPEED = "observation.speed"


@dataclass
class TempoOptions:
    """The speed-conditioning fields added to an upstream policy config (``--policy.<field>=...`` on the CLI).

    Attributes:
        conditioning: ``text`` (the paper's default: the prompt says the speed), ``modulation`` (phi_mod(log s) added
            to the flow-time embedding; zero-initialized) or ``soft_prompt`` (P learned tokens per training speed,
            between the image and the language tokens).
        speeds: the training speeds (VSTA draws one per sample) and the soft-prompt anchors.
        default_speed: the speed of a batch that carries no ``observation.speed`` (1x: the upstream behaviour).
        text_template: the text prefix, ``{speed}`` spelled canonically (``0.75``, ``1``, ``1.25``).
        soft_prompt_tokens: P, tokens per anchor (paper: 8).
        out_of_range: soft prompt, a speed outside the anchors: ``error`` or ``clamp``.
        modulation_hidden: hidden width of phi_mod.
        vsta: under ``lerobot-train``, wrap the training dataset in :class:`lerobot_policy_tempo.VSTADataset`.
        vsta_layout: tempovla action layout preset of the dataset's actions (LIBERO: ``libero``).
        vsta_mode: ``exact`` or ``paper`` re-timing.
        vsta_seed: None for fresh randomness on every draw (online VSTA); an int makes sample i a pure function of
            (seed, i).
    """

    conditioning: str = "text"
    speeds: list[float] = field(default_factory=lambda: [0.5, 0.75, 1.0, 1.25, 1.5])
    default_speed: float = 1.0
    text_template: str = "Perform the task at {speed}x speed. "
    soft_prompt_tokens: int = 8
    out_of_range: str = "error"
    modulation_hidden: int = 128
    vsta: bool = True
    vsta_layout: str = "libero"
    vsta_mode: str = "exact"
    vsta_seed: int | None = None

    def validate_tempo(self) -> None:
        """One-line ``ValueError`` naming the first bad speed option."""
        if self.conditioning not in CONDITIONINGS:
            raise unknown_choice(self.conditioning, CONDITIONINGS, "conditioning")
        self.speeds = sorted(parse_speeds(self.speeds))
        check_speed(self.default_speed, "default_speed")
        TextPrefix(self.text_template)
        if self.soft_prompt_tokens < 1:
            raise ValueError(f"soft_prompt_tokens must be >= 1, got {self.soft_prompt_tokens}")
        if self.out_of_range not in OUT_OF_RANGE:
            raise unknown_choice(self.out_of_range, OUT_OF_RANGE, "out_of_range policy")
        if self.modulation_hidden < 1:
            raise ValueError(f"modulation_hidden must be >= 1, got {self.modulation_hidden}")
        if self.vsta_layout not in ActionLayout.preset_names():
            raise unknown_choice(self.vsta_layout, ActionLayout.preset_names(), "vsta_layout")
        if self.vsta_mode not in MODES:
            raise unknown_choice(self.vsta_mode, MODES, "vsta_mode")


def speed_tensor(speed: Any, batch_size: int, what: str = "speed") -> torch.Tensor:
    """A scalar, ``(B,)`` or ``(B, 1)`` speed as a float32 ``(B,)`` tensor; a bad value is a one-line ``ValueError``."""
    s = torch.as_tensor(speed, dtype=torch.float32).detach()
    if s.dim() == 0:
        s = s.expand(batch_size)
    s = s.reshape(s.shape[0], -1)[:, -1] if s.dim() > 1 else s
    if s.shape[0] != batch_size:
        raise ValueError(f"{what} has {s.shape[0]} entries for a batch of {batch_size}")
    bad = ~torch.isfinite(s) | (s <= 0)
    if bool(bad.any()):
        raise ValueError(f"{what} must be a finite number > 0, got {s[bad][0].item()!r}")
    return s


def batch_speed(batch: dict[str, Any], speed: Any, default: float, batch_size: int) -> torch.Tensor:
    """The speed of each sample: the explicit ``speed`` argument, else ``observation.speed``, else ``default``."""
    if speed is not None:
        return speed_tensor(speed, batch_size)
    if OBS_SPEED in batch:
        return speed_tensor(batch[OBS_SPEED], batch_size, OBS_SPEED)
    return speed_tensor(default, batch_size, "default_speed")


def check_text_speed(batch: dict[str, Any], speed: Any, conditioning: str, batch_size: int) -> None:
    """With text conditioning the speed is in the prompt, tokenized by the preprocessor: a different ``speed=``
    here would silently be ignored, so it is refused."""
    if conditioning != "text" or speed is None:
        return
    asked = speed_tensor(speed, batch_size)
    in_prompt = batch_speed(batch, None, 1.0, batch_size)
    if not torch.allclose(asked, in_prompt.to(asked.device)):
        raise ValueError(
            f"text conditioning: speed={asked.tolist()} but the prompt was tokenized at {in_prompt.tolist()}; "
            f"set {OBS_SPEED} in the observation before the preprocessor instead"
        )


@contextlib.contextmanager
def speed_scope(model: torch.nn.Module, speed: torch.Tensor) -> Iterator[None]:
    """Make ``speed`` visible to the model's embedding hooks for one forward / sampling call.

    The upstream ``forward`` / ``sample_actions`` call ``embed_prefix`` / ``embed_suffix`` with fixed signatures;
    passing the speed down explicitly would mean copying those methods. The scope sets it for exactly one call and
    always clears it, so a stale speed never leaks into the next batch.
    """
    model.speed = speed
    try:
        yield
    finally:
        model.speed = None


def current_speed(model: torch.nn.Module, batch_size: int) -> torch.Tensor:
    """The speed set by :func:`speed_scope`; calling the model outside one is a bug, not a silent 1x."""
    s = getattr(model, "speed", None)
    if s is None:
        raise RuntimeError("speed-conditioned model called outside speed_scope (use the policy's methods)")
    if s.shape[0] != batch_size:
        raise ValueError(f"speed has {s.shape[0]} entries for a batch of {batch_size}")
    return s


def insert_tokens(
    tokens: torch.Tensor,
    embs: torch.Tensor,
    pad_masks: torch.Tensor,
    att_masks: torch.Tensor,
    position: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Put ``(B, P, d)`` soft-prompt tokens at ``position`` of a prefix (``embs (B, L, d)``, masks ``(B, L)``).

    They are real tokens (pad mask True) in the bidirectional prefix block (attention mask 0, like images and text).
    """
    b, p = tokens.shape[:2]
    ones = torch.ones(b, p, dtype=pad_masks.dtype, device=pad_masks.device)
    zeros = torch.zeros(b, p, dtype=att_masks.dtype, device=att_masks.device)
    tokens = tokens.to(embs.dtype)
    return (
        torch.cat([embs[:, :position], tokens, embs[:, position:]], dim=1),
        torch.cat([pad_masks[:, :position], ones, pad_masks[:, position:]], dim=1),
        torch.cat([att_masks[:, :position], zeros, att_masks[:, position:]], dim=1),
    )


@ProcessorStepRegistry.register(name="tempo_speed_prompt")
@dataclass
class SpeedPromptStep(ProcessorStep):
    """Preprocessor step: every transition leaves with ``observation.speed`` set, and with text conditioning its task
    prefixed with the speed (``"Perform the task at 1.25x speed. " + task``) before tokenization.

    A transition without ``observation.speed`` gets ``default_speed``, so the speed the prompt was built with always
    travels on to the policy (which checks an explicit ``select_action(..., speed=)`` against it).
    """

    conditioning: str = "text"
    text_template: str = "Perform the task at {speed}x speed. "
    default_speed: float = 1.0
    task_key: str = "task"

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        transition = transition.copy()
        observation = dict(transition.get(TransitionKey.OBSERVATION) or {})
        data = dict(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {})
        tasks = data.get(self.task_key)
        state = observation.get("observation.state")
        if isinstance(tasks, list | tuple):
            n = len(tasks)
        else:  # no task list: the batch size is the state's (1 for an unbatched observation)
            n = state.shape[0] if isinstance(state, torch.Tensor) and state.dim() > 1 else 1
        raw = torch.as_tensor(observation.get(OBS_SPEED, self.default_speed))
        speed = speed_tensor(raw, n if raw.dim() == 0 else raw.shape[0], OBS_SPEED)
        observation[OBS_SPEED] = speed[:, None]
        if self.conditioning == "text" and tasks is not None:
            prefix = TextPrefix(self.text_template)
            if isinstance(tasks, str):
                data[self.task_key] = prefix(tasks, float(speed[0]))
            else:
                if len(tasks) != speed.shape[0]:
                    raise ValueError(f"{len(tasks)} tasks but {speed.shape[0]} speeds in {OBS_SPEED}")
                data[self.task_key] = [prefix(t, float(s)) for t, s in zip(tasks, speed.tolist(), strict=True)]
        transition[TransitionKey.OBSERVATION] = observation
        transition[TransitionKey.COMPLEMENTARY_DATA] = data
        return transition

    def get_config(self) -> dict[str, Any]:
        return {
            "conditioning": self.conditioning,
            "text_template": self.text_template,
            "default_speed": self.default_speed,
            "task_key": self.task_key,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


def insert_after(steps: Sequence[ProcessorStep], kind: type, step: ProcessorStep) -> list[ProcessorStep]:
    """``steps`` with ``step`` placed right after the first step of class ``kind`` (an error if there is none)."""
    out = list(steps)
    for i, s in enumerate(out):
        if isinstance(s, kind):
            return [*out[: i + 1], step, *out[i + 1 :]]
    raise ValueError(f"no {kind.__name__} in the upstream preprocessor to insert {type(step).__name__} after")


__all__ = [
    "OBS_SPEED",
    "SpeedPromptStep",
    "TempoOptions",
    "batch_speed",
    "check_text_speed",
    "current_speed",
    "format_speed",
    "insert_after",
    "insert_tokens",
    "speed_scope",
    "speed_tensor",
]
