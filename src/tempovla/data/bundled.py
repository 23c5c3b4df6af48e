"""Real human teleoperation demonstrations shipped with tempovla.

Trimmed copies (actions, simulator states and environment attributes) of the demonstrations bundled with robosuite 1.4.0
(MIT License, Copyright (c) 2022 Stanford Vision and Learning Lab and UT Robot Perception and Learning Lab; the
license text is in ``tempovla/assets/robosuite_teleop/LICENSE-robosuite``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

#: name -> (file, action layout, what it is)
BUNDLED = {
    "handover": ("handover.hdf5", "bimanual_eef", "TwoArmHandover, 7 demos, 14-dim bimanual OSC_POSE, two grippers"),
    "lift": ("lift.hdf5", "libero", "Lift, 3 demos, 7-dim OSC_POSE keyboard teleoperation, mostly zero actions"),
    "wipe": ("wipe.hdf5", "eef_delta_no_gripper", "Wipe, 1 demo, 6-dim OSC_POSE, no gripper"),
}


def bundled_path(name: str) -> Path:
    """Path of a bundled demonstration file."""
    if name not in BUNDLED:
        raise ValueError(f"unknown bundled dataset {name!r}; available: {', '.join(BUNDLED)}")
    return Path(str(resources.files("tempovla") / "assets" / "robosuite_teleop" / BUNDLED[name][0]))
