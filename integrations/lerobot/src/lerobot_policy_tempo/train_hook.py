"""``lerobot-train`` / ``lerobot-eval`` with a tempo policy: online-VSTA training data, and a preprocessor whose speed
step follows the policy config.

LeRobot builds the training dataset in ``lerobot.scripts.lerobot_train`` (``make_train_eval_datasets``) and offers no
dataset hook to plugins. ``lerobot-train``'s and ``lerobot-eval``'s ``main()`` import plugins
(``register_third_party_plugins()``) before they do any work, so importing this package there can wrap two names in
the running script's module:

* ``make_train_eval_datasets`` (train only): for a policy whose config is a
  :class:`lerobot_policy_tempo.common.TempoOptions` with ``vsta=True`` the training dataset becomes a
  :class:`lerobot_policy_tempo.VSTADataset`; ``--policy.vsta=false`` trains on the plain 1x data (a baseline);
* ``make_pre_post_processors``: a preprocessor loaded from a checkpoint gets the speed step when it has none (an
  upstream checkpoint, ``--policy.pretrained_path=lerobot/pi05_base``: without it the text prefix would never reach
  the prompt), and an existing speed step takes ``conditioning``, ``text_template`` and ``default_speed`` from the
  policy config, so ``lerobot-eval --policy.path=RUN --policy.default_speed=1.5`` evaluates at 1.5x.

Any other policy gets LeRobot's objects untouched, and outside those two scripts nothing is patched. A script that
imports this package *before* ``lerobot.scripts.lerobot_train`` and then calls its ``main()`` should call
:func:`install_train_hook` once ``lerobot_train`` is imported (an import-time call that came first found nothing).
"""

from __future__ import annotations

import logging
import sys
from typing import Any

log = logging.getLogger(__name__)
TRAIN_MODULE = "lerobot.scripts.lerobot_train"
EVAL_MODULE = "lerobot.scripts.lerobot_eval"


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
    """A tempo policy's preprocessor with exactly one speed step, configured as the policy config says."""
    from lerobot.processor import AddBatchDimensionProcessorStep

    from lerobot_policy_tempo.common import SpeedPromptStep, TempoOptions, insert_after

    if not isinstance(policy_cfg, TempoOptions):
        return pre, post
    steps = [s for s in pre.steps if isinstance(s, SpeedPromptStep)]
    if not steps:
        step = SpeedPromptStep(policy_cfg.conditioning, policy_cfg.text_template, policy_cfg.default_speed)
        pre.steps = insert_after(pre.steps, AddBatchDimensionProcessorStep, step)
        log.info("tempovla: added the speed step to the loaded preprocessor")
    for step in steps:
        step.conditioning = policy_cfg.conditioning
        step.text_template = policy_cfg.text_template
        step.default_speed = float(policy_cfg.default_speed)
    return pre, post


def install_train_hook() -> bool:
    """Wrap the loaded ``lerobot_train`` / ``lerobot_eval`` module(s) (once); True when a hook is in place."""
    modules = [sys.modules.get(TRAIN_MODULE), sys.modules.get(EVAL_MODULE)]
    main = sys.modules.get("__main__")
    if main is not None and getattr(getattr(main, "__spec__", None), "name", None) in (TRAIN_MODULE, EVAL_MODULE):
        modules.append(main)  # python -m lerobot.scripts.lerobot_train
    done = False
    for module in modules:
        processors = getattr(module, "make_pre_post_processors", None)
        if processors is None:
            continue
        if getattr(processors, "_tempovla", False):
            done = True
            continue

        def make_pre_post_processors(policy_cfg: Any, *args: Any, _original: Any = processors, **kw: Any):
            return with_speed_step(policy_cfg, *_original(policy_cfg, *args, **kw))

        make_pre_post_processors._tempovla = True  # type: ignore[attr-defined]
        module.make_pre_post_processors = make_pre_post_processors
        datasets = getattr(module, "make_train_eval_datasets", None)
        if datasets is not None:

            def make_train_eval_datasets(cfg: Any, _original: Any = datasets) -> tuple[Any, Any]:
                return wrap_datasets(cfg, *_original(cfg))

            module.make_train_eval_datasets = make_train_eval_datasets
        done = True
    return done
