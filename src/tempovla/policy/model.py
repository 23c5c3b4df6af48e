"""The compact flow-matching VLA: pi0.5's structure at a size a CPU trains in minutes.

::

    prefix  = [state tokens | image tokens (small CNN) | soft prompt (P tokens, soft_prompt only) | language tokens]
              -> prefix transformer (bidirectional, padding masked)
    expert  = H noisy action tokens; each block: adaRMSNorm(cond) -> attention over [prefix ; actions]
              -> adaRMSNorm(cond) -> MLP;   cond = time_mlp(sinusoid(t)) (+ phi_mod(s), modulation only)
    output  = velocity (B, H, D), trained by flow matching (see :mod:`tempovla.policy.flow` for the time convention)

Language tokens are the frozen MiniLM's token-level features of the prompt (the instruction, prefixed with
"Perform the task at <s>x speed. " under the ``text`` scheme). States and actions are normalized inside the model with
statistics stored as buffers, so a checkpoint carries them and a missing statistic fails loading.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tempovla.policy import flow
from tempovla.policy.conditioning import (
    SoftPromptBank,
    SpeedModulation,
    TextPrefix,
    _speed_tensor,
    sinusoidal_embedding,
)
from tempovla.policy.config import ModelConfig, resolve_speed
from tempovla.policy.text import TextEncoder
from tempovla.policy.transforms import camera_images
from tempovla.policy.vision import ImageEncoder

log = logging.getLogger(__name__)

#: Statistics a model needs; each is a ``(width,)`` array.
STAT_KEYS = ("state.mean", "state.std", "action.mean", "action.std")
#: A standard deviation below this is treated as 1 (a constant dimension is centred, not blown up).
STD_FLOOR = 1e-4


class Normalizer(nn.Module):
    """Affine normalization of states and actions; the statistics are buffers saved with the weights.

    Args:
        state_dim: S.
        action_dim: D.
    """

    def __init__(self, state_dim: int, action_dim: int) -> None:
        super().__init__()
        self.register_buffer("state_mean", torch.zeros(state_dim))
        self.register_buffer("state_std", torch.ones(state_dim))
        self.register_buffer("action_mean", torch.zeros(action_dim))
        self.register_buffer("action_std", torch.ones(action_dim))
        self.register_buffer("initialized", torch.zeros((), dtype=torch.bool))

    def set_stats(self, stats: Mapping[str, Any]) -> None:
        """Set from a ``{key: (width,) array}`` dict with every key of :data:`STAT_KEYS` (no silent defaults)."""
        missing = [k for k in STAT_KEYS if k not in stats]
        if missing:
            raise ValueError(f"normalization statistics are missing key {missing[0]!r}")
        for key in STAT_KEYS:
            buf = getattr(self, key.replace(".", "_"))
            value = torch.as_tensor(np.asarray(stats[key]), dtype=torch.float32)
            if value.shape != buf.shape:
                raise ValueError(f"statistic {key!r} has shape {tuple(value.shape)}, expected {tuple(buf.shape)}")
            if not bool(torch.isfinite(value).all()):
                raise ValueError(f"statistic {key!r} has a non-finite value")
            if key.endswith("std"):
                value = torch.where(value < STD_FLOOR, torch.ones_like(value), value)
            buf.copy_(value)
        self.initialized.fill_(True)

    def _check(self) -> None:
        if not bool(self.initialized):
            raise RuntimeError("the normalizer has no statistics: call set_stats() or load a checkpoint")

    def state(self, x: torch.Tensor) -> torch.Tensor:
        self._check()
        return (x - self.state_mean) / self.state_std

    def action(self, a: torch.Tensor) -> torch.Tensor:
        self._check()
        return (a - self.action_mean) / self.action_std

    def unaction(self, a: torch.Tensor) -> torch.Tensor:
        self._check()
        return a * self.action_std + self.action_mean


def _rms(x: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + eps)


def ada_rms_norm(x: torch.Tensor, mod: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """pi0.5's adaRMSNorm: ``y = x / rms(x) * (1 + scale) + shift`` and a residual ``gate = 1 + g``.

    Args:
        x: ``(B, N, d)`` tokens.
        mod: ``(B, 3 d)`` = (scale, shift, g), a projection of the conditioning vector (flow time + phi_mod(s)).

    Returns:
        ``(B, N, d)`` normalized tokens and ``(B, 1, d)`` gate.
    """
    scale, shift, gate = mod[:, None, :].chunk(3, dim=-1)
    return _rms(x) * (1.0 + scale) + shift, 1.0 + gate


class ExpertBlock(nn.Module):
    """One action-expert layer: the action tokens attend to the (cached) prefix and to each other."""

    def __init__(self, d: int, heads: int, mlp_ratio: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(d, 3 * d)
        self.prefix_kv = nn.Linear(d, 2 * d)
        self.proj = nn.Linear(d, d)
        self.mlp = nn.Sequential(nn.Linear(d, mlp_ratio * d), nn.GELU(approximate="tanh"), nn.Linear(mlp_ratio * d, d))

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        return x.view(b, n, self.heads, d // self.heads).transpose(1, 2)

    def cache_prefix(self, prefix: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Keys and values of the prefix, ``2 x (B, heads, L, d / heads)``: computed once per chunk, reused per step."""
        k, v = self.prefix_kv(prefix).chunk(2, dim=-1)
        return self._split(k), self._split(v)

    def forward(
        self,
        x: torch.Tensor,
        mods: tuple[torch.Tensor, torch.Tensor],
        prefix_kv: tuple[torch.Tensor, torch.Tensor],
        attn_mask: torch.Tensor,
    ) -> torch.Tensor:
        """``x (B, H, d)``; ``mods``: the two adaRMSNorm modulations ``(B, 3 d)`` of this block."""
        h, gate = ada_rms_norm(x, mods[0])
        q, k, v = (self._split(t) for t in self.qkv(h).chunk(3, dim=-1))
        k = torch.cat([prefix_kv[0], k], dim=2)
        v = torch.cat([prefix_kv[1], v], dim=2)
        att = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask)
        b, _, n, _ = att.shape
        x = x + gate * self.proj(att.transpose(1, 2).reshape(b, n, -1))
        h, gate = ada_rms_norm(x, mods[1])
        return x + gate * self.mlp(h)


class TempoPolicy(nn.Module):
    """A speed-conditioned flow-matching policy predicting chunks of H actions.

    Args:
        config: the model's shape and conditioning scheme; ``config.state_dim`` must be set.
        text_encoder: shared frozen MiniLM features (one per process is enough); created when omitted.
    """

    def __init__(self, config: ModelConfig, text_encoder: TextEncoder | None = None) -> None:
        super().__init__()
        if config.state_dim < 1:
            raise ValueError("ModelConfig.state_dim must be set (>= 1) before building a model")
        self.config = c = config
        d = c.d_model
        self.text_encoder = text_encoder if text_encoder is not None else TextEncoder(c.max_text_tokens)
        if self.text_encoder.max_tokens != c.max_text_tokens:
            raise ValueError(
                f"text encoder keeps {self.text_encoder.max_tokens} tokens, config wants {c.max_text_tokens}"
            )
        self.text_prefix = TextPrefix()
        self.normalizer = Normalizer(c.state_input_dim, c.action_dim)

        self.state_proj = nn.Linear(c.state_input_dim, c.state_tokens * d)
        self.state_pos = nn.Parameter(torch.randn(c.state_tokens, d) * 0.02)
        self.image_encoder = (
            ImageEncoder(d, c.image_encoder, encoder_size=c.encoder_size, shift=c.image_shift) if c.image_keys else None
        )
        self.camera_embed = nn.Parameter(torch.randn(len(c.image_keys), 1, d) * 0.02) if c.image_keys else None
        self.text_proj = nn.Linear(c.text_dim, d)
        self.text_pos = nn.Parameter(torch.randn(c.max_text_tokens, d) * 0.02)
        self.soft_prompt = (
            SoftPromptBank(c.speed_anchors, c.soft_prompt_tokens, d, out_of_range=c.out_of_range)
            if c.conditioning == "soft_prompt"
            else None
        )
        layer = nn.TransformerEncoderLayer(
            d, c.num_heads, c.mlp_ratio * d, dropout=0.0, activation="gelu", batch_first=True, norm_first=True
        )
        self.prefix_encoder = (
            nn.TransformerEncoder(layer, c.prefix_layers, enable_nested_tensor=False) if c.prefix_layers else None
        )
        self.prefix_norm = nn.LayerNorm(d)

        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d), nn.SiLU())
        self.speed_mod = SpeedModulation(d, c.mod_hidden) if c.conditioning == "modulation" else None
        self.action_in = nn.Linear(c.action_dim, d)
        self.action_pos = nn.Parameter(torch.randn(c.horizon, d) * 0.02)
        self.blocks = nn.ModuleList(ExpertBlock(d, c.num_heads, c.mlp_ratio) for _ in range(c.expert_layers))
        # Every adaRMSNorm's (scale, shift, gate) from one projection of the conditioning vector: two per block and
        # the final norm. Small, not zero: trained from scratch, the time signal must reach the blocks at once.
        self.num_norms = 2 * c.expert_layers + 1
        self.ada_proj = nn.Linear(d, self.num_norms * 3 * d)
        nn.init.normal_(self.ada_proj.weight, std=0.02)
        nn.init.zeros_(self.ada_proj.bias)
        self.action_out = nn.Linear(d, c.action_dim)

    # ------------------------------------------------------------------------------------------------------- prefix
    def prompts(self, instructions: Sequence[str], speed: torch.Tensor) -> list[str]:
        """The language input of each sample: the speed goes into the words only under the ``text`` scheme."""
        if self.config.conditioning == "text":
            return [self.text_prefix(ins, float(s)) for ins, s in zip(instructions, speed.tolist(), strict=True)]
        return list(instructions)

    def embed_prefix(
        self,
        state: torch.Tensor,
        instructions: Sequence[str],
        speed: torch.Tensor,
        images: Mapping[str, torch.Tensor] | None = None,
        *,
        generator: torch.Generator | None = None,
        shift: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Encode the prefix.

        Args:
            state: ``(B, S)`` normalized states.
            instructions: B task instructions.
            speed: ``(B,)`` commanded speeds.
            images: ``{key: (B, H, W, 3) uint8}`` for every ``config.image_keys``.
            generator: the random shift's draws in training (:mod:`tempovla.policy.vision`), unless ``shift``
                ``(B, cameras, 2)`` gives them (uniform in ``[0, 1)``, drawn per sample by the dataset).

        Returns:
            ``(B, L, d)`` encoded prefix and ``(B, L)`` bool mask (True = a real token).
        """
        c = self.config
        b = state.shape[0]
        tokens = [self.state_proj(state).view(b, c.state_tokens, -1) + self.state_pos]
        if self.image_encoder is not None:
            images = images or {}
            missing = [k for k in c.image_keys if k not in images]
            if missing:
                raise ValueError(f"observation is missing image {missing[0]!r}")
            # one encoder call for every camera (one batch of B * cameras images: fewer, larger convolutions)
            frames = torch.cat([images[key] for key in c.image_keys], dim=0)
            draws = None if shift is None else shift.transpose(0, 1).reshape(-1, 2)  # camera-major, as the frames
            per_camera = self.image_encoder(frames, generator=generator, shift=draws).chunk(len(c.image_keys), dim=0)
            tokens.extend(t + self.camera_embed[i] for i, t in enumerate(per_camera))
        before_language = torch.cat(tokens, dim=1)
        feats, text_mask = self.text_encoder.encode(self.prompts(instructions, speed))
        language = self.text_proj(feats.to(state.device)) + self.text_pos
        x = torch.cat([before_language, language], dim=1)
        mask = torch.cat(
            [
                torch.ones(b, before_language.shape[1], dtype=torch.bool, device=state.device),
                text_mask.to(state.device),
            ],
            dim=1,
        )
        if self.soft_prompt is not None:
            # Between the image and language tokens, as in the paper.
            x, mask = self.soft_prompt.insert(x, mask, before_language.shape[1], speed)
        if self.prefix_encoder is not None:
            x = self.prefix_encoder(x, src_key_padding_mask=~mask)
        return self.prefix_norm(x), mask

    # ------------------------------------------------------------------------------------------------------- expert
    def condition(self, t: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """The vector that drives every adaRMSNorm, ``(B, d)``: the flow-time embedding (+ phi_mod(s))."""
        cond = self.time_mlp(sinusoidal_embedding(t, self.config.d_model))
        if self.speed_mod is not None:
            cond = self.speed_mod.condition(cond, speed)
        return cond

    def modulations(self, t: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """Every adaRMSNorm's modulation, ``(B, 2 L + 1, 3 d)``, from the flow time ``t (B,)`` and speed ``(B,)``.

        They depend on (t, s) only, so sampling computes those of all Euler steps in one call.
        """
        return self.ada_proj(self.condition(t, speed)).view(t.shape[0], self.num_norms, -1)

    def velocity(
        self,
        x_t: torch.Tensor,
        mods: torch.Tensor,
        prefix_kv: list[tuple[torch.Tensor, torch.Tensor]],
        attn_mask: torch.Tensor,
    ) -> torch.Tensor:
        """``(B, H, D)`` noisy normalized actions -> ``(B, H, D)`` velocity, given ``modulations(t, s)``."""
        h = self.action_in(x_t) + self.action_pos
        for i, (block, kv) in enumerate(zip(self.blocks, prefix_kv, strict=True)):
            h = block(h, (mods[:, 2 * i], mods[:, 2 * i + 1]), kv, attn_mask)
        h, _ = ada_rms_norm(h, mods[:, -1])
        return self.action_out(h)

    def _expert_inputs(self, prefix: torch.Tensor, mask: torch.Tensor):
        kv = [block.cache_prefix(prefix) for block in self.blocks]
        b, h = prefix.shape[0], self.config.horizon
        full = torch.cat([mask, torch.ones(b, h, dtype=torch.bool, device=mask.device)], dim=1)
        return kv, full[:, None, None, :]

    # ---------------------------------------------------------------------------------------------------- public API
    def forward(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """``compute_loss``: DistributedDataParallel synchronises gradients through ``forward`` only."""
        return self.compute_loss(batch)

    def compute_loss(self, batch: Mapping[str, Any], *, generator: torch.Generator | None = None) -> torch.Tensor:
        """Per-sample flow-matching loss, ``(B,)``, over the valid target steps only.

        Args:
            batch: ``state (B, S)``, ``actions (B, H, D)`` (raw, un-normalized), ``action_mask (B, H)`` bool,
                ``speed (B,)``, ``instruction`` (B strings), ``images/<key> (B, H, W, 3)`` uint8 when configured;
                optionally ``noise (B, H, D)`` and ``time (B,)`` (the dataset draws them per sample, which makes a
                step independent of how the batch is split across processes); otherwise drawn with ``generator``.
        """
        c = self.config
        state = self.normalizer.state(batch["state"].float())
        actions = self.normalizer.action(batch["actions"].float())
        if actions.shape[1:] != (c.horizon, c.action_dim):
            raise ValueError(
                f"target actions have shape {tuple(actions.shape[1:])}, model predicts ({c.horizon}, {c.action_dim})"
            )
        speed = _speed_tensor(batch["speed"], state.shape[0]).to(state.device)
        mask = batch["action_mask"].bool()
        noise = batch.get("noise")
        noise = torch.randn(actions.shape, generator=generator).to(actions) if noise is None else noise.to(actions)
        t = batch.get("time")
        t = flow.sample_time(actions.shape[0], c.time_sampling, generator=generator) if t is None else t
        t = t.to(actions)
        images = camera_images(batch, c.image_keys)
        shift = batch.get("shift")
        prefix, pmask = self.embed_prefix(state, batch["instruction"], speed, images, generator=generator, shift=shift)
        kv, attn_mask = self._expert_inputs(prefix, pmask)
        pred = self.velocity(flow.interpolate(noise, actions, t), self.modulations(t, speed), kv, attn_mask)
        return flow.masked_mse(pred, flow.target_velocity(noise, actions), mask)

    def resolve_speeds(self, speed: torch.Tensor, out_of_range: str | None = None) -> torch.Tensor:
        """``(B,)`` requested speeds -> ``(B,)`` speeds the model runs at (the range rule, clamps logged)."""
        rule = out_of_range or self.config.out_of_range
        requested = speed.tolist()
        served = [resolve_speed(x, self.config.speed_range, rule) for x in requested]
        if served == requested:
            return speed
        for x, y in zip(requested, served, strict=True):
            if x != y:
                log.warning("speed %g is outside the training range; clamped to %g", x, y)
                break
        return torch.tensor(served, dtype=torch.float32)

    @torch.inference_mode()
    def sample_actions(
        self,
        obs: Mapping[str, Any],
        *,
        speed: float | Sequence[float] | torch.Tensor,
        num_steps: int | None = None,
        noise: torch.Tensor | None = None,
        out_of_range: str | None = None,
    ) -> torch.Tensor:
        """Predict a chunk of H actions at a commanded speed.

        A speed outside the training range (``config.speed_range``) is refused or clamped to the nearest end, by
        :func:`~tempovla.policy.config.resolve_speed` under ``config.out_of_range``: the same rule for every
        conditioning scheme and for ``tempovla serve``. A clamp is logged.

        Args:
            obs: ``state`` ``(B, S)`` or ``(S,)`` (raw), ``instruction`` (a string or B strings), and
                ``images/<key>`` ``(B, H, W, 3)`` / ``(H, W, 3)`` uint8 when configured.
            speed: a scalar or ``(B,)``.
            num_steps: Euler steps (default ``config.num_inference_steps``).
            noise: ``(B, H, D)`` starting noise, for deterministic tests.
            out_of_range: ``"error"`` or ``"clamp"`` instead of ``config.out_of_range`` (the evaluator clamps a
                single-speed baseline it is told to run at other speeds).

        Returns:
            ``(B, H, D)`` float32 actions in the data's units.
        """
        c = self.config
        device = self.action_out.weight.device
        state = torch.as_tensor(np.asarray(obs["state"], dtype=np.float32), device=device)
        single = state.dim() == 1
        state = state[None] if single else state
        if state.shape[-1] != c.state_input_dim:
            past = f" ({c.state_dim} now and {c.state_dim} from {c.history_lag} steps ago)" if c.history_lag else ""
            raise ValueError(
                f"state has width {state.shape[-1]}, this policy was trained on width {c.state_input_dim}{past} (a run "
                "trained on data from another simulator state layout: retrain it on data generated by this version)"
            )
        b = state.shape[0]
        ins = obs["instruction"]
        instructions = [ins] * b if isinstance(ins, str) else list(ins)
        s = self.resolve_speeds(_speed_tensor(speed, b), out_of_range).to(device)
        images = {}
        for key, img in camera_images(obs, c.image_keys).items():
            img = torch.as_tensor(np.asarray(img), device=device)
            images[key] = img[None] if single else img
        prefix, pmask = self.embed_prefix(self.normalizer.state(state), instructions, s, images)
        kv, attn_mask = self._expert_inputs(prefix, pmask)
        x0 = torch.randn(b, c.horizon, c.action_dim, device=device) if noise is None else noise.to(device).float()
        n = num_steps or c.num_inference_steps
        if n < 1:
            raise ValueError(f"num_steps must be >= 1, got {n}")
        # The Euler times are i / n; the modulations of all n steps in one batched call, looked up by step below.
        times = torch.arange(n, device=device, dtype=torch.float32) / n
        mods = self.modulations(times.repeat_interleave(b), s.repeat(n)).view(n, b, self.num_norms, -1)

        def velocity(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            return self.velocity(x, mods[round(float(t[0]) * n)], kv, attn_mask)

        return self.normalizer.unaction(flow.euler_integrate(velocity, x0, n))
