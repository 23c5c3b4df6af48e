"""``smolvla_tempo``: SmolVLA's config plus the speed options (:class:`lerobot_policy_tempo.common.TempoOptions`)."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig
from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig

from lerobot_policy_tempo.common import TempoOptions


@PreTrainedConfig.register_subclass("smolvla_tempo")
@dataclass
class SmolVLATempoConfig(TempoOptions, SmolVLAConfig):
    """SmolVLA with a speed input. Every upstream field keeps its meaning and default."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.validate_tempo()
        if self.conditioning == "soft_prompt" and self.prefix_length > 0:
            # The soft prompt goes between the image and the language tokens; a padded fixed-length prefix would
            # push real tokens past prefix_length.
            raise ValueError(f"soft_prompt conditioning needs prefix_length <= 0, got {self.prefix_length}")
