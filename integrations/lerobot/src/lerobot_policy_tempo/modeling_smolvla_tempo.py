"""``SmolVLATempoPolicy``: SmolVLA whose action chunks follow a commanded speed (TempoVLA Section 3.3).

* ``text``: nothing changes in the network; :class:`lerobot_policy_tempo.common.SpeedPromptStep` writes the speed
  into the prompt before tokenization.
* ``modulation``: phi_mod(log s) is added to the sinusoidal flow-time embedding, the time half of the input of
  ``action_time_mlp_in`` (SmolVLA fuses time and action there; it has no adaRMSNorm). phi_mod's last layer starts at
  zero, so an upstream checkpoint gives identical actions until training moves it.
* ``soft_prompt``: the P tokens of the anchor nearest s go between the image and the language tokens.

The speed of a call: ``speed=`` on ``select_action`` / ``predict_action_chunk``, else the batch's ``observation.speed``
(which the training wrapper and the preprocessor set), else ``default_speed``.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy, VLAFlowMatching
from lerobot.utils.import_utils import require_package

from lerobot_policy_tempo.common import batch_speed, check_text_speed, current_speed, insert_tokens, speed_scope
from lerobot_policy_tempo.configuration_smolvla_tempo import SmolVLATempoConfig
from tempovla.policy.conditioning import SoftPromptBank, SpeedModulation


class TempoVLAFlowMatching(VLAFlowMatching):
    """SmolVLA's flow-matching model with the speed hooks of the configured scheme."""

    def __init__(self, config: SmolVLATempoConfig, rtc_processor: Any = None) -> None:
        super().__init__(config, rtc_processor=rtc_processor)
        self.speed: torch.Tensor | None = None  # set by speed_scope for one call
        if config.conditioning == "modulation":
            self.speed_mod = SpeedModulation(self.vlm_with_expert.expert_hidden_size, config.modulation_hidden)
            self.action_time_mlp_in.register_forward_pre_hook(self._add_speed_to_time)
        elif config.conditioning == "soft_prompt":
            width = self.vlm_with_expert.config.text_config.hidden_size
            self.soft_prompt = SoftPromptBank(
                config.speeds, config.soft_prompt_tokens, width, out_of_range=config.out_of_range
            )

    def _add_speed_to_time(self, module: torch.nn.Module, args: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor]:
        (x,) = args  # (B, H, 2 * d): [action embedding | sinusoidal time embedding]
        d = x.shape[-1] // 2
        mod = self.speed_mod(current_speed(self, x.shape[0])).to(x.dtype)
        return (torch.cat([x[..., :d], x[..., d:] + mod[:, None, :]], dim=-1),)

    def embed_prefix(self, images, img_masks, lang_tokens, lang_masks, state=None):
        embs, pad_masks, att_masks = super().embed_prefix(images, img_masks, lang_tokens, lang_masks, state=state)
        if self.config.conditioning != "soft_prompt":
            return embs, pad_masks, att_masks
        # SmolVLA's prefix is [images | language | one state token] (no padding: prefix_length <= 0 is validated).
        position = embs.shape[1] - lang_tokens.shape[1] - 1
        tokens = self.soft_prompt(current_speed(self, embs.shape[0]).to(embs.device))
        return insert_tokens(tokens, embs, pad_masks, att_masks, position)


class SmolVLATempoPolicy(SmolVLAPolicy):
    """SmolVLA + a speed input; the loss, like upstream SmolVLA's, ignores ``action_is_pad`` steps."""

    config_class = SmolVLATempoConfig
    name = "smolvla_tempo"

    def __init__(self, config: SmolVLATempoConfig, **kwargs: Any) -> None:
        # SmolVLAPolicy.__init__ with our model class: building the upstream model first would cost a second
        # backbone construction just to replace it.
        require_package("transformers", extra="smolvla")
        PreTrainedPolicy.__init__(self, config)
        config.validate_features()
        self.config = config
        self.init_rtc_processor()
        self.model = TempoVLAFlowMatching(config, rtc_processor=self.rtc_processor)
        self.reset()

    def _speed(self, batch: dict[str, Any], speed: Any) -> torch.Tensor:
        n = batch["observation.state"].shape[0]
        check_text_speed(batch, speed, self.config.conditioning, n)
        return batch_speed(batch, speed, self.config.default_speed, n).to(batch["observation.state"].device)

    def forward(self, batch, noise=None, time=None, reduction: str = "mean"):
        with speed_scope(self.model, self._speed(batch, None)):
            return super().forward(batch, noise=noise, time=time, reduction=reduction)

    @torch.no_grad()
    def predict_action_chunk(self, batch, noise=None, speed: Any = None, **kwargs):
        """``(B, chunk_size, action_dim)`` actions at ``speed`` (scalar or ``(B,)``; default: ``observation.speed``)."""
        with speed_scope(self.model, self._speed(batch, speed)):
            return super().predict_action_chunk(batch, noise=noise, **kwargs)

    @torch.no_grad()
    def select_action(self, batch, noise=None, speed: Any = None, **kwargs):
        """One action; a new chunk (when the queue is empty) is predicted at ``speed``: the speed is per chunk."""
        with speed_scope(self.model, self._speed(batch, speed)):
            return super().select_action(batch, noise=noise, **kwargs)
