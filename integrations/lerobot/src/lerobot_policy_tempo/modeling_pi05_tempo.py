"""``PI05TempoPolicy``: pi0.5 whose action chunks follow a commanded speed (TempoVLA Section 3.3).

* ``text``: the network is upstream's; :class:`lerobot_policy_tempo.common.SpeedPromptStep` writes the speed into the
  task before pi0.5's prompt (``Task: ..., State: ...;\\nAction:``) is built and tokenized.
* ``modulation``: phi_mod(log s) is added to the flow-time embedding that ``embed_suffix`` returns as ``adarms_cond``,
  the condition of every adaRMSNorm of the action expert (``PiGemmaRMSNorm``). phi_mod's last layer starts at zero,
  so a pretrained pi0.5 checkpoint loads and acts identically until training moves it.
* ``soft_prompt``: the P tokens of the anchor nearest s go between the image and the language tokens.

Two fixes over upstream 0.6.1: the loss honours ``action_is_pad`` (upstream averages over padded steps past an
episode's end too), and ``from_pretrained`` refuses a checkpoint it could not load (upstream prints a warning and
returns random weights) while allowing exactly our new speed modules to be absent.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import torch
from lerobot.policies.pi05.modeling_pi05 import PI05Policy, PI05Pytorch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS
from lerobot.utils.import_utils import require_package

from lerobot_policy_tempo.common import batch_speed, check_text_speed, current_speed, insert_tokens, speed_scope
from lerobot_policy_tempo.configuration_pi05_tempo import PI05TempoConfig
from tempovla.policy.conditioning import SoftPromptBank, SpeedModulation

#: Parameters a pretrained upstream pi0.5 checkpoint does not have.
NEW_MODULES = ("model.speed_mod.", "model.soft_prompt.")


class PI05TempoPytorch(PI05Pytorch):
    """pi0.5's model with the speed hooks of the configured scheme."""

    def __init__(self, config: PI05TempoConfig, rtc_processor: Any = None) -> None:
        super().__init__(config, rtc_processor=rtc_processor)
        self.speed: torch.Tensor | None = None  # set by speed_scope for one call
        if config.conditioning == "modulation":
            self.speed_mod = SpeedModulation(self.time_mlp_out.out_features, config.modulation_hidden)
        elif config.conditioning == "soft_prompt":
            width = self.paligemma_with_expert.paligemma.config.text_config.hidden_size
            self.soft_prompt = SoftPromptBank(
                config.speeds, config.soft_prompt_tokens, width, out_of_range=config.out_of_range
            )

    def embed_prefix(self, images, img_masks, tokens, masks):
        embs, pad_masks, att_masks = super().embed_prefix(images, img_masks, tokens, masks)
        if self.config.conditioning != "soft_prompt":
            return embs, pad_masks, att_masks
        position = embs.shape[1] - tokens.shape[1]  # pi0.5's prefix is [images | language]
        soft = self.soft_prompt(current_speed(self, embs.shape[0]).to(embs.device))
        return insert_tokens(soft, embs, pad_masks, att_masks, position)

    def embed_suffix(self, noisy_actions, timestep):
        action_emb, pad_masks, att_masks, adarms_cond = super().embed_suffix(noisy_actions, timestep)
        if self.config.conditioning == "modulation":
            adarms_cond = self.speed_mod.condition(adarms_cond, current_speed(self, adarms_cond.shape[0]))
        return action_emb, pad_masks, att_masks, adarms_cond


class PI05TempoPolicy(PI05Policy):
    """pi0.5 + a speed input, with a loss that ignores ``action_is_pad`` steps."""

    config_class = PI05TempoConfig
    name = "pi05_tempo"

    def __init__(self, config: PI05TempoConfig, **kwargs: Any) -> None:
        # PI05Policy.__init__ with our model class (building upstream's first would construct the backbone twice).
        require_package("transformers", extra="pi")
        PreTrainedPolicy.__init__(self, config)
        config.validate_features()
        self.config = config
        self.init_rtc_processor()
        self.model = PI05TempoPytorch(config, rtc_processor=self.rtc_processor)
        if config.gradient_checkpointing:
            self.model.gradient_checkpointing_enable()
        self.model.to(config.device)
        self.reset()
        self._load_report: tuple[list[str], list[str]] | str | None = None

    def _speed(self, batch: dict[str, Any], speed: Any) -> torch.Tensor:
        n = batch[OBS_LANGUAGE_TOKENS].shape[0]
        check_text_speed(batch, speed, self.config.conditioning, n)
        return batch_speed(batch, speed, self.config.default_speed, n).to(batch[OBS_LANGUAGE_TOKENS].device)

    def forward(
        self,
        batch: dict[str, Any],
        reduction: str = "mean",
        noise: torch.Tensor | None = None,
        time: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict]:
        """Flow-matching loss over the valid steps only: ``action_is_pad`` steps (past the episode end, or past a
        re-timed chunk's end) count neither in the numerator nor in the denominator.

        Args:
            batch: the preprocessed batch.
            reduction: ``"mean"`` (a scalar) or ``"none"`` (``(B,)``, each sample's mean over its valid steps).
            noise, time: the flow noise ``(B, H, max_action_dim)`` and time ``(B,)``; sampled when None (tests pass
                them for determinism).
        """
        images, img_masks = self._preprocess_images(batch)
        tokens, masks = batch[OBS_LANGUAGE_TOKENS], batch[OBS_LANGUAGE_ATTENTION_MASK]
        actions = self.prepare_action(batch)
        if noise is None:
            noise = self.model.sample_noise(actions.shape, actions.device)
        if time is None:
            time = self.model.sample_time(actions.shape[0], actions.device)
        with speed_scope(self.model, self._speed(batch, None)):
            losses = self.model.forward(images, img_masks, tokens, masks, actions, noise, time)
        action_dim = self.config.output_features[ACTION].shape[0]
        losses = losses[:, :, :action_dim]  # (B, H, D)
        pad = batch.get("action_is_pad")
        valid = (
            torch.ones(losses.shape[:2], dtype=losses.dtype, device=losses.device)
            if pad is None
            else (~pad).to(losses.dtype)
        )
        per_step = losses.mean(dim=2) * valid  # (B, H)
        loss_dict = {
            "loss_per_dim": ((losses * valid[..., None]).sum(dim=(0, 1)) / valid.sum().clamp_min(1))
            .detach()
            .cpu()
            .tolist(),
            "valid_fraction": float(valid.mean()),
        }
        if reduction == "none":
            per_sample = per_step.sum(dim=1) / valid.sum(dim=1).clamp_min(1)
            loss_dict["loss"] = per_sample.mean().item()
            return per_sample, loss_dict
        loss = per_step.sum() / valid.sum().clamp_min(1)
        loss_dict["loss"] = loss.item()
        return loss, loss_dict

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Any], speed: Any = None, **kwargs: Any) -> torch.Tensor:
        """``(B, chunk_size, action_dim)`` actions at ``speed`` (scalar or ``(B,)``; default: ``observation.speed``)."""
        with speed_scope(self.model, self._speed(batch, speed)):
            return super().predict_action_chunk(batch, **kwargs)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Any], speed: Any = None) -> torch.Tensor:
        """One action; a new chunk (when the queue is empty) is predicted at ``speed``: the speed is per chunk."""
        self.eval()
        if len(self._action_queue) == 0:
            actions = self.predict_action_chunk(batch, speed=speed)[:, : self.config.n_action_steps]
            self._action_queue.extend(actions.transpose(0, 1))
        return self._action_queue.popleft()

    def reset(self) -> None:
        super().reset()
        self._action_queue = deque(maxlen=self.config.n_action_steps)

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        # Upstream's from_pretrained loads through here and swallows any exception; keep what happened so that
        # from_pretrained below can fail loudly instead of returning random weights.
        try:
            result = super().load_state_dict(state_dict, strict=False, assign=assign)
        except RuntimeError as exc:  # mis-shaped tensors: raised even with strict=False
            lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
            self._load_report = next((ln for ln in lines if "mismatch" in ln), lines[0])
            raise
        missing = [k for k in result.missing_keys if not k.startswith(NEW_MODULES)]
        self._load_report = (missing, list(result.unexpected_keys))
        if strict and (missing or result.unexpected_keys):
            raise RuntimeError(f"state dict mismatch: missing {missing[:5]}, unexpected {result.unexpected_keys[:5]}")
        return result

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config=None, strict: bool = True, **kwargs):
        """Load a pi0.5 or pi0.5-tempo checkpoint. Only our new speed modules may be missing (they keep their
        zero / random initialization); any other missing or unexpected key, or a file that did not load, raises."""
        policy = super().from_pretrained(pretrained_name_or_path, config=config, strict=False, **kwargs)
        report = policy._load_report
        if report is None:
            raise ValueError(f"{pretrained_name_or_path}: no model.safetensors could be loaded")
        if isinstance(report, str):
            raise ValueError(f"{pretrained_name_or_path}: checkpoint does not fit pi05_tempo ({report})")
        missing, unexpected = report
        if strict and (missing or unexpected):
            raise ValueError(
                f"{pretrained_name_or_path}: checkpoint does not match pi05_tempo: {len(missing)} missing "
                f"(first {missing[:3]}), {len(unexpected)} unexpected (first {unexpected[:3]})"
            )
        return policy
