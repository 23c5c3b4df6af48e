"""The three ways a speed s enters a VLA (TempoVLA Section 3.3).

Each needs only one of two hooks that flow-matching VLAs such as pi0.5 and SmolVLA already have:

* :class:`TextPrefix` edits the instruction: no architectural change at all (the paper's default);
* :class:`SpeedModulation` adds ``phi_mod(s)`` to the flow-time embedding that drives adaptive RMSNorm in every
  action-expert block (the time-embedding hook);
* :class:`SoftPromptBank` inserts P learned tokens of the anchor nearest ``s`` into the prefix-token sequence,
  between the image and the language tokens (the prefix hook).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn

from tempovla.common import check_speed, format_speed, unknown_choice
from tempovla.policy.config import OUT_OF_RANGE

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TextPrefix:
    """``"Perform the task at <s>x speed. " + instruction``, the paper's default scheme.

    Args:
        template: the prefix, with ``{speed}`` where the canonical speed goes.
    """

    template: str = "Perform the task at {speed}x speed. "

    def __post_init__(self) -> None:
        if "{speed}" not in self.template:
            raise ValueError(f"text prefix template {self.template!r} has no '{{speed}}' placeholder")

    def __call__(self, instruction: str, speed: float) -> str:
        return self.template.format(speed=format_speed(speed)) + instruction


def _speed_tensor(speed: torch.Tensor | float | Sequence[float], batch: int | None = None) -> torch.Tensor:
    s = torch.as_tensor(speed, dtype=torch.float32)
    if s.dim() == 0:
        s = s.expand(batch if batch is not None else 1)
    if s.dim() != 1:
        raise ValueError(f"speed must be a scalar or a (B,) tensor, got shape {tuple(s.shape)}")
    bad = ~torch.isfinite(s) | (s <= 0)
    if bool(bad.any()):
        raise ValueError(f"speed must be a finite number > 0, got {s[bad][0].item()!r}")
    return s


class SpeedModulation(nn.Module):
    """phi_mod(s): a two-layer MLP on log s, added to the flow-time embedding.

    log s makes 0.5x and 2x symmetric about 1x (and 1x maps to 0). The last layer starts at zero, so adding
    phi_mod to a pretrained model leaves it unchanged at initialization: ``phi_mod(s) == 0`` for every s.

    Args:
        dim: width of the time embedding it is added to.
        hidden: hidden width.
    """

    def __init__(self, dim: int, hidden: int = 128) -> None:
        super().__init__()
        self.fc1 = nn.Linear(1, hidden)
        self.fc2 = nn.Linear(hidden, dim)
        nn.init.zeros_(self.fc2.weight)
        nn.init.zeros_(self.fc2.bias)

    def forward(self, speed: torch.Tensor | float) -> torch.Tensor:
        """``(B,)`` speeds -> ``(B, dim)`` embedding."""
        s = _speed_tensor(speed).to(self.fc1.weight.device)
        return self.fc2(torch.nn.functional.silu(self.fc1(torch.log(s)[:, None])))

    def condition(self, time_embedding: torch.Tensor, speed: torch.Tensor | float) -> torch.Tensor:
        """The time-embedding hook: ``(B, dim)`` -> ``(B, dim)`` with phi_mod(s) added."""
        s = _speed_tensor(speed, time_embedding.shape[0])
        return time_embedding + self(s).to(time_embedding.dtype)


class SoftPromptBank(nn.Module):
    """A learnable ``(K, P, d)`` tensor: P soft-prompt tokens for each of K training-speed anchors.

    In training the speed is one of the anchors; at inference the anchor nearest the requested speed is used,
    ``k* = argmin_k |s - s_k|``. A speed outside ``[min anchor, max anchor]`` (beyond a relative tolerance) raises a
    ``ValueError`` or is clamped to the nearest end with a logged warning, per ``out_of_range``.

    Args:
        anchors: the K training speeds.
        num_tokens: P (paper default 8).
        dim: token width d.
        out_of_range: ``"error"`` or ``"clamp"``.
        tolerance: relative slack at both ends, so a float round-off of an end anchor is not "outside".
    """

    def __init__(
        self,
        anchors: Sequence[float],
        num_tokens: int = 8,
        dim: int = 128,
        *,
        out_of_range: str = "error",
        tolerance: float = 1e-6,
    ) -> None:
        super().__init__()
        if out_of_range not in OUT_OF_RANGE:
            raise unknown_choice(out_of_range, OUT_OF_RANGE, "out_of_range policy")
        values = sorted({check_speed(a, "soft-prompt anchor") for a in anchors})
        if not values:
            raise ValueError("a soft-prompt bank needs at least one anchor speed")
        self.register_buffer("anchors", torch.tensor(values, dtype=torch.float32), persistent=True)
        self.tokens = nn.Parameter(torch.randn(len(values), num_tokens, dim) * 0.02)
        self.out_of_range = out_of_range
        self.tolerance = tolerance

    def index(self, speed: torch.Tensor | float | Sequence[float]) -> torch.Tensor:
        """``(B,)`` speeds -> ``(B,)`` long index of the nearest anchor (ties go to the slower anchor)."""
        s = _speed_tensor(speed).to(self.anchors.device)
        lo, hi = float(self.anchors[0]), float(self.anchors[-1])
        outside = (s < lo * (1 - self.tolerance)) | (s > hi * (1 + self.tolerance))
        if bool(outside.any()):
            bad = float(s[outside][0])
            msg = f"speed {bad:g} is outside the soft-prompt anchors' range [{lo:g}, {hi:g}]"
            if self.out_of_range == "error":
                raise ValueError(msg + " (set out_of_range='clamp' to use the nearest end)")
            log.warning("%s; clamped to %g", msg, lo if bad < lo else hi)
        # The paper's rule, argmin |s - s_k|, taken literally (not in log space) so results compare with it.
        return torch.argmin((s[:, None] - self.anchors[None, :]).abs(), dim=1)

    def forward(self, speed: torch.Tensor | float | Sequence[float]) -> torch.Tensor:
        """``(B,)`` speeds -> ``(B, P, d)`` tokens of the nearest anchors."""
        return self.tokens[self.index(speed)]

    def insert(
        self, prefix: torch.Tensor, mask: torch.Tensor, position: int, speed: torch.Tensor | float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The prefix hook: put the P tokens at ``position`` of a prefix-token sequence.

        Args:
            prefix: ``(B, L, d)`` tokens (images first, then language, in pi0.5's order).
            mask: ``(B, L)`` bool, True for real tokens.
            position: where the soft prompt goes (the number of image/state tokens before the language).
            speed: ``(B,)`` or a scalar.

        Returns:
            ``(B, L + P, d)`` tokens and ``(B, L + P)`` mask.
        """
        b = prefix.shape[0]
        soft = self(_speed_tensor(speed, b)).to(prefix.dtype)
        ones = torch.ones(b, soft.shape[1], dtype=torch.bool, device=mask.device)
        tokens = torch.cat([prefix[:, :position], soft, prefix[:, position:]], dim=1)
        return tokens, torch.cat([mask[:, :position], ones, mask[:, position:]], dim=1)


def sinusoidal_embedding(t: torch.Tensor, dim: int, min_period: float = 4e-3, max_period: float = 4.0) -> torch.Tensor:
    """pi0's sine-cosine embedding of the flow time: ``(B,)`` in [0, 1] -> ``(B, dim)``."""
    if dim % 2:
        raise ValueError(f"sinusoidal embedding needs an even width, got {dim}")
    fraction = torch.linspace(0.0, 1.0, dim // 2, dtype=torch.float32, device=t.device)
    period = min_period * (max_period / min_period) ** fraction
    angle = (2 * math.pi / period)[None, :] * t.float()[:, None]
    return torch.cat([torch.sin(angle), torch.cos(angle)], dim=1)
