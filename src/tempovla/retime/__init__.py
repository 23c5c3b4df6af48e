"""The re-timing core (VSTA): layouts, segmentation, re-timing, tempo normalization, statistics. numpy only."""

from tempovla.retime.core import (
    MODES,
    Retimed,
    RetimedBatch,
    additive_motion,
    check_speed,
    motion_error,
    retime,
    retime_batch,
    speed_fraction,
    validate_actions,
)
from tempovla.retime.layout import ActionLayout, Part
from tempovla.retime.segment import MODE_NAMES, motion_modes, segment, segment_modes

__all__ = [
    "MODES",
    "MODE_NAMES",
    "ActionLayout",
    "Part",
    "Retimed",
    "RetimedBatch",
    "additive_motion",
    "check_speed",
    "motion_error",
    "motion_modes",
    "retime",
    "retime_batch",
    "segment",
    "segment_modes",
    "speed_fraction",
    "validate_actions",
]
