"""``lerobot-train`` with a tempo policy trains on online-VSTA data.

LeRobot builds the training dataset in ``lerobot.scripts.lerobot_train`` (``make_train_eval_datasets``) and offers no
dataset hook to plugins. ``lerobot-train``'s ``main()`` imports plugins (``register_third_party_plugins()``) before it
calls ``train()``, so importing this package there can wrap that one function: for a policy whose config is a
:class:`lerobot_policy_tempo.common.TempoOptions` with ``vsta=True`` the training dataset becomes a
:class:`lerobot_policy_tempo.VSTADataset`; any other policy gets LeRobot's datasets untouched, and outside
``lerobot-train`` nothing is patched. ``--policy.vsta=false`` trains a tempo policy on the plain 1x data (a baseline).
The same hook gives a preprocessor loaded from an upstream checkpoint (``--policy.pretrained_path``) its speed step.

A script that imports this package *before* ``lerobot.scripts.lerobot_train`` and then calls its ``main()`` should call
:func:`install_train_hook` once ``lerobot_train`` is imported (an import-time call that came first found nothing).
"""

from __future__ import annotations

import logging
import sys
from typing import Any

log = logging.getLogger(__name__)
TRAIN_MODULE = "lerobot.scripts.lerobot_train"


def wrap_datasets(cfg: Any, train: Any, evaluation: Any) -> tuple[Any, Any]:
    """The (train, eval) datasets for ``cfg``: train wrapped in VSTA when the policy asks for it."""
    from lerobot_policy_tempo.common import TempoOptions
    from lerobot_policy_tempo.dataset import VSTADataset

    policy = getattr(cfg, "policy", None)
    if not isinstance(policy, TempoOptions) or not policy.vsta:
        return train, evaluation
    wrapped = VSTADataset(train, policy.speeds, policy.vsta_layout, mode=policy.vsta_mode, seed=policy.vsta_seed)
    log.info(
        "tempovla: online VSTA at speeds %s (%s re-timing, layout %s)",
        policy.speeds,
        policy.vsta_mode,
        policy.vsta_layout,
    )
    return wrapped, evaluation


def with_speed_step(policy_cfg: Any, pre: Any, post: Any) -> tuple[Any, Any]:
    """Give a tempo policy's preprocessor its speed step when it lacks one.

    ``lerobot-train --policy.pretrained_path=lerobot/pi05_base`` loads the *checkpoint's* saved pipelines, which were
    made for upstream pi0.5: without this, the text prefix would silently never reach the prompt.
    """
    from lerobot.processor import AddBatchDimensionProcessorStep

    from lerobot_policy_tempo.common import SpeedPromptStep, TempoOptions, insert_after

    if not isinstance(policy_cfg, TempoOptions) or any(isinstance(s, SpeedPromptStep) for s in pre.steps):
        return pre, post
    step = SpeedPromptStep(policy_cfg.conditioning, policy_cfg.text_template, policy_cfg.default_speed)
    pre.steps = insert_after(pre.steps, AddBatchDimensionProcessorStep, step)
    log.info("tempovla: added the speed step to the pretrained preprocessor")
    return pre, post


def install_train_hook() -> bool:
    """Wrap ``make_train_eval_datasets`` of a loaded ``lerobot_train`` module (once); True when the hook is in place."""
    modules = [sys.modules.get(TRAIN_MODULE)]
    main = sys.modules.get("__main__")
    if main is not None and getattr(getattr(main, "__spec__", None), "name", None) == TRAIN_MODULE:
        modules.append(main)  # python -m lerobot.scripts.lerobot_train
    done = False
    for module in modules:
        original = getattr(module, "make_train_eval_datasets", None)
        if original is None:
            continue
        if getattr(original, "_tempovla", False):
            done = True
            continue

        def make_train_eval_datasets(cfg: Any, _original: Any = original) -> tuple[Any, Any]:
            return wrap_datasets(cfg, *_original(cfg))

        make_train_eval_datasets._tempovla = True  # type: ignore[attr-defined]
        module.make_train_eval_datasets = make_train_eval_datasets
        original_processors = module.make_pre_post_processors

        def make_pre_post_processors(policy_cfg: Any, *args: Any, _original: Any = original_processors, **kw: Any):
            return with_speed_step(policy_cfg, *_original(policy_cfg, *args, **kw))

        module.make_pre_post_processors = make_pre_post_processors
        done = True
    return done
