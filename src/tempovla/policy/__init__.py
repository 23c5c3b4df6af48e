"""The speed-conditioned policy (TempoVLA Section 3.3): conditioning schemes, a compact flow-matching VLA, training.

Needs the ``policy`` extra (torch, safetensors, the offline MiniLM). Importing this package is free: the torch-backed
names below load on first use, so ``tempovla --help`` never pays for torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "ModelConfig": "tempovla.policy.config",
    "TrainConfig": "tempovla.policy.config",
    "PRESETS": "tempovla.policy.config",
    "TextPrefix": "tempovla.policy.conditioning",
    "SpeedModulation": "tempovla.policy.conditioning",
    "SoftPromptBank": "tempovla.policy.conditioning",
    "format_speed": "tempovla.common",
    "TextEncoder": "tempovla.policy.text",
    "TempoPolicy": "tempovla.policy.model",
    "VSTADataset": "tempovla.policy.dataset",
    "train": "tempovla.policy.train",
    "load_policy": "tempovla.policy.train",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'tempovla.policy' has no attribute {name!r}")
    try:
        module = importlib.import_module(_EXPORTS[name])
    except ImportError as exc:
        raise ImportError(f"{exc}; the policy needs its extra: pip install 'tempovla[policy]'") from exc
    return getattr(module, name)
