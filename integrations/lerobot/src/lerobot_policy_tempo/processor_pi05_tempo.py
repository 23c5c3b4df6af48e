"""``make_pi05_tempo_pre_post_processors``: pi0.5's pipelines with the speed step, and a configurable tokenizer."""

from __future__ import annotations

from typing import Any

from lerobot.policies.pi05.processor_pi05 import Pi05PrepareStateTokenizerProcessorStep
from lerobot.processor import (
    AbsoluteActionsProcessorStep,
    RelativeActionsProcessorStep,
    TokenizerProcessorStep,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)

from lerobot_policy_tempo.common import SpeedPromptStep
from lerobot_policy_tempo.configuration_pi05_tempo import PI05TempoConfig


def make_pi05_tempo_pre_post_processors(config: PI05TempoConfig, dataset_stats: dict[str, Any] | None = None):
    """Upstream 0.6.1's pi0.5 pipelines (same steps, same order) with :class:`SpeedPromptStep` after the batch
    dimension, before the prompt is built; the tokenizer is ``config.tokenizer_name`` (upstream hard-codes the hub's
    PaliGemma tokenizer, which an offline machine cannot fetch)."""
    relative_step = RelativeActionsProcessorStep(
        enabled=config.use_relative_actions,
        exclude_joints=getattr(config, "relative_exclude_joints", []),
        action_names=getattr(config, "action_feature_names", None),
    )
    steps = make_default_policy_processor_steps(config, dataset_stats)
    input_steps = [
        steps.rename_observations,
        steps.add_batch_dim,
        SpeedPromptStep(config.conditioning, config.text_template, config.default_speed),
        relative_step,
        steps.normalize,  # before the state is discretized into the prompt, as upstream
        Pi05PrepareStateTokenizerProcessorStep(max_state_dim=config.max_state_dim),
        TokenizerProcessorStep(
            tokenizer_name=config.tokenizer_name,
            max_length=config.tokenizer_max_length,
            padding_side="right",
            padding="max_length",
        ),
        steps.to_device,
    ]
    output_steps = [
        steps.unnormalize,
        AbsoluteActionsProcessorStep(enabled=config.use_relative_actions, relative_step=relative_step),
        steps.to_cpu,
    ]
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=output_steps)
