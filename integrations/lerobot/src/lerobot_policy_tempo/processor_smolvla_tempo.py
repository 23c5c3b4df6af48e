"""``make_smolvla_tempo_pre_post_processors``: SmolVLA's pipelines with the speed step before tokenization."""

from __future__ import annotations

from typing import Any

from lerobot.policies.smolvla.processor_smolvla import make_smolvla_pre_post_processors
from lerobot.processor import AddBatchDimensionProcessorStep, make_policy_processor_pipelines

from lerobot_policy_tempo.common import SpeedPromptStep, insert_after
from lerobot_policy_tempo.configuration_smolvla_tempo import SmolVLATempoConfig


def make_smolvla_tempo_pre_post_processors(config: SmolVLATempoConfig, dataset_stats: dict[str, Any] | None = None):
    """Upstream SmolVLA's pre/post-processors with :class:`SpeedPromptStep` right after the batch dimension is added
    (so tasks are lists, one per sample) and before the newline and tokenizer steps."""
    pre, post = make_smolvla_pre_post_processors(config, dataset_stats)
    step = SpeedPromptStep(config.conditioning, config.text_template, config.default_speed)
    return make_policy_processor_pipelines(
        input_steps=insert_after(pre.steps, AddBatchDimensionProcessorStep, step), output_steps=list(post.steps)
    )
