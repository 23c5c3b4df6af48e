"""``pi05_tempo``: pi0.5's config plus the speed options (:class:`lerobot_policy_tempo.common.TempoOptions`)."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig
from lerobot.policies.pi05.configuration_pi05 import PI05Config

from lerobot_policy_tempo.common import TempoOptions


@PreTrainedConfig.register_subclass("pi05_tempo")
@dataclass
class PI05TempoConfig(TempoOptions, PI05Config):
    """pi0.5 with a speed input. Every upstream field keeps its meaning and default.

    Attributes:
        tokenizer_name: the PaliGemma tokenizer (upstream hard-codes ``google/paligemma-3b-pt-224``); a local
            directory works offline.
    """

    tokenizer_name: str = "google/paligemma-3b-pt-224"

    def __post_init__(self) -> None:
        super().__post_init__()
        self.validate_tempo()
