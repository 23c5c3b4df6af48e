"""Speed spent where it is safe: free space fast, contact slow, decided from the robot's own state only.

The scheduler never reads an object's pose, so it serves a vision policy (or a real robot) as well as a state
policy in simulation. At each chunk boundary it reads the robot's proprioception as a :class:`RobotState` (the
finger width and its change since the last boundary, the hand's pace over the last chunk, how far the hand is below
its height at the episode's start, the gripper command of the last chunk) and names the phase (:func:`robot_phase`):

============  =========================================================================================  ===========
phase         when                                                                                       speed
============  =========================================================================================  ===========
``grasp``     the fingers close, or the command turned to close, and the hand is not at transit pace     ``slow``
``release``   the same, opening                                                                          ``slow``
``carry``     the gripper is commanded closed on something (wider than ``empty_width``), hand at transit  ``carry``
``pinched``   the same, held thinner than ``pinched_width`` (a bowl by its rim, a bottle by its neck)     ``pinched``
``place``     something held, the hand slower than transit pace (lift-off, setting down, a knob)         ``slow``
``transit``   an open empty hand at transit pace, or any empty hand within ``high`` of the start height  ``fast``
``push``      a closed fist (narrower than ``empty_width``) that moves: pushing a plate, closing a door   ``medium``
``approach``  an open empty hand slower than transit pace, or at any pace once it has aligned (below)     ``medium``
``align``     an empty hand slower than ``approach_pace``: the fine alignment before a grasp              ``slow``
============  =========================================================================================  ===========

An empty hand that aligned (below ``high``, and not in the ``settle`` chunks right after a grasp or a release,
where the hand pauses on its way out) is about to make contact: the straight descent onto the object that follows
moves at transit pace but is the approach, until a grasp or a release, or until the hand is back within ``high`` of
its start height.

The hand's pace is its travel per environment step over the last chunk divided by that chunk's commanded speed: the
pace the policy moves at in 1x terms, so a fast chunk in free space does not read as more free. The finger rules
(:data:`~tempovla.control.context.GRIP_EPS`, ``OPEN_WIDTH``, ``PINCHED_WIDTH``, :func:`finger_width`) are the
phase scheduler's. The defaults were read off the scripted experts' demonstrations of the four LIBERO suites at 1x:
transit runs at 6-10 mm per step, the approach slows to 0-5; fingers closed on nothing measure under 2.5 mm, on a
bowl's rim 3-5, on a can or a mug 20-65. Every speed is clamped into the policy's training range, and ``fast`` unset
is the top of that range, at most 3 (:func:`~tempovla.control.policy_access.default_fast`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tempovla.common import check_speed
from tempovla.control.context import (
    GRIP_EPS,
    OPEN_WIDTH,
    PINCHED_WIDTH,
    ChunkContext,
    finger_width,
)
from tempovla.control.policy_access import clamp_speed, policy_speed_range, speed_tiers

#: Options of ``safe:key=value,...``.
SAFE_OPTIONS = ("fast", "carry", "pinched", "medium", "slow", "pace", "high")
#: The phases :func:`robot_phase` tells apart, in table order.
SAFE_PHASES = ("grasp", "release", "carry", "pinched", "place", "transit", "push", "approach", "align")
#: Hand pace (m per environment step, in 1x terms) at and above which the hand is in transit.
TRANSIT_PACE = 0.004
#: Hand pace below which an empty hand is aligning for a grasp.
APPROACH_PACE = 0.0015
#: Within this height (m) below the episode's start an empty hand is in free space (the start pose is above the scene).
HIGH = 0.05
#: Fingers closed narrower than this (m) hold nothing: a fist (pushing, closing a door) or a missed grasp.
EMPTY_WIDTH = 0.0025


@dataclass(frozen=True)
class RobotState:
    """What the robot's own state says at a chunk boundary.

    Attributes:
        width: the finger width (m).
        width_change: its change since the last chunk boundary (m); 0 at the first.
        pace: the hand's travel per environment step over the last chunk, divided by that chunk's commanded speed
            (m per 1x step); None at the first chunk.
        drop: how far the hand is below its height at the episode's first chunk (m; negative above it).
        grip_command: the last executed gripper command (+1 close, -1 open in LIBERO); None before any.
        grip_switched: the gripper command changed sign within the last chunk or from the chunk before.
        aligned: the empty hand has aligned for contact since the last grasp or release (the module docstring).
    """

    width: float
    width_change: float = 0.0
    pace: float | None = None
    drop: float = 0.0
    grip_command: float | None = None
    grip_switched: bool = False
    aligned: bool = False


def robot_phase(
    state: RobotState,
    *,
    grip_eps: float = GRIP_EPS,
    open_width: float = OPEN_WIDTH,
    pinched_width: float = PINCHED_WIDTH,
    empty_width: float = EMPTY_WIDTH,
    transit_pace: float = TRANSIT_PACE,
    approach_pace: float = APPROACH_PACE,
    high: float = HIGH,
) -> str:
    """The phase (one of :data:`SAFE_PHASES`) that ``state`` shows, by the rules of the module docstring, in order."""
    at_transit_pace = state.pace is not None and state.pace >= transit_pace
    gripping = abs(state.width_change) > grip_eps or state.grip_switched
    if gripping and not at_transit_pace:  # fingers that move with the hand in flight are no contact
        closing = state.grip_command > 0 if state.grip_command is not None else state.width_change < 0
        return "grasp" if closing else "release"
    closed = state.grip_command > 0 if state.grip_command is not None else state.width < open_width
    if closed and state.width > empty_width:  # holding something
        if state.pace is not None and not at_transit_pace:
            return "place"
        return "pinched" if state.width < pinched_width else "carry"
    if state.drop < high:
        return "transit"
    if state.pace is not None and state.pace < approach_pace:
        return "align"
    if closed:  # a fist below the start height: without a force sensor, moving it is taken as pushing
        return "push"
    if state.aligned or not at_transit_pace:  # the first chunk (no pace yet) below the start is an approach too
        return "approach"
    return "transit"


@dataclass
class SafeSpeedScheduler:
    """Free space fast, contact slow, from the robot's own state (see the module docstring).

    Args:
        fast: transit speed; unset, the top of the policy's training range, at most 3 (2 when unknown).
        carry: speed of a firm grasp in transit; ``fast`` unless set.
        pinched: speed of a thin grasp (a rim, a neck) in transit; ``medium`` unless set.
        medium: approach speed; unset, midway between ``slow`` and ``fast``.
        slow: speed of grasping, releasing, placing and aligning.
        pace: the transit pace (m per 1x step).
        high: how far below its start height an empty hand still counts as in free space (m).
        settle: chunks after a grasp or a release in which an aligning hand does not count as aligned.
        approach_pace, empty_width, grip_eps, open_width, pinched_width: the other thresholds (Python only).
    """

    fast: float | None = None
    carry: float | None = None
    pinched: float | None = None
    medium: float | None = None
    slow: float = 1.0
    pace: float = TRANSIT_PACE
    high: float = HIGH
    settle: int = 3
    approach_pace: float = APPROACH_PACE
    empty_width: float = EMPTY_WIDTH
    grip_eps: float = GRIP_EPS
    open_width: float = OPEN_WIDTH
    pinched_width: float = PINCHED_WIDTH
    name: str = "safe"
    fallback: float = field(default=1.0, init=False)
    _range: tuple[float, float] | None = field(default=None, init=False, repr=False)
    _speeds: dict = field(default_factory=dict, init=False, repr=False)
    _memory: dict = field(default_factory=dict, init=False, repr=False)
    _phases: list = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        for what in ("fast", "carry", "pinched", "medium", "slow"):
            if getattr(self, what) is not None:
                check_speed(getattr(self, what), f"safe scheduler {what} speed")
        if not 0 <= self.approach_pace <= self.pace:
            raise ValueError(
                f"safe scheduler needs 0 <= approach_pace <= pace, got approach_pace={self.approach_pace}, "
                f"pace={self.pace}"
            )
        if not 0 < self.empty_width < self.pinched_width <= self.open_width:
            raise ValueError(
                "safe scheduler needs 0 < empty_width < pinched_width <= open_width, got "
                f"{self.empty_width}, {self.pinched_width}, {self.open_width}"
            )
        self._resolve(None)
        self.reset()

    # ------------------------------------------------------------------------------------------------ Scheduler API
    def bind(self, policy: Any) -> None:
        """The episode's policy: its training speed range sets ``fast`` (when unset) and clamps every tier."""
        self._resolve(policy_speed_range(policy))

    def speed(self, ctx: ChunkContext) -> float:
        state = self.observe(ctx)
        phase = robot_phase(
            state,
            grip_eps=self.grip_eps,
            open_width=self.open_width,
            pinched_width=self.pinched_width,
            empty_width=self.empty_width,
            transit_pace=self.pace,
            approach_pace=self.approach_pace,
            high=self.high,
        )
        self._phases.append(phase)
        self._remember(phase, state)
        return self._speeds[phase]

    def min_speed(self) -> float:
        return min(self._speeds.values())

    def reset(self) -> None:
        self._memory = {}
        self._phases = []

    def stats(self) -> dict:
        return {
            "phases": list(self._phases),
            "phase_chunks": {p: self._phases.count(p) for p in SAFE_PHASES if p in self._phases},
            "speeds": dict(self._speeds),
            "speed_range": list(self._range) if self._range is not None else None,
        }

    # ------------------------------------------------------------------------------------------------------ signal
    def observe(self, ctx: ChunkContext) -> RobotState:
        """The :class:`RobotState` at ``ctx``, relative to the last boundary this episode (remembered for the next)."""
        mem = self._memory
        pos = np.asarray(ctx.obs["robot0_eef_pos"], dtype=np.float64)
        width = finger_width(ctx.obs)
        commands = [] if ctx.last_actions is None else [float(a[-1]) for a in np.asarray(ctx.last_actions)]
        if "command" in mem:
            commands = [mem["command"], *commands]
        pace = None
        if "pos" in mem and ctx.step > mem["step"]:
            last_speed = ctx.history[-1] if ctx.history else 1.0
            pace = float(np.linalg.norm(pos - mem["pos"])) / (ctx.step - mem["step"]) / last_speed
        state = RobotState(
            width=width,
            width_change=width - mem["width"] if "width" in mem else 0.0,
            pace=pace,
            drop=mem.get("start_z", float(pos[2])) - float(pos[2]),
            grip_command=commands[-1] if commands else None,
            grip_switched=any(c > 0 for c in commands) and any(c < 0 for c in commands),
            aligned=mem.get("aligned", False),
        )
        mem.setdefault("start_z", float(pos[2]))
        mem.update(pos=pos, width=width, step=ctx.step)
        if commands:
            mem["command"] = commands[-1]
        return state

    def _remember(self, phase: str, state: RobotState) -> None:
        """Whether the empty hand has aligned for contact, for the next chunks."""
        mem = self._memory
        mem["since_grip"] = 0 if phase in ("grasp", "release") else mem.get("since_grip", self.settle) + 1
        if phase in ("grasp", "release") or state.drop < self.high:
            mem["aligned"] = False
        elif phase == "align" and mem["since_grip"] > self.settle:
            mem["aligned"] = True

    # ------------------------------------------------------------------------------------------------------ helpers
    def _resolve(self, speed_range: tuple[float, float] | None) -> None:
        self._range = speed_range
        fast, medium, slow = speed_tiers(speed_range, self.fast, self.medium, self.slow)
        carry = fast if self.carry is None else clamp_speed(self.carry, speed_range)
        pinched = medium if self.pinched is None else clamp_speed(self.pinched, speed_range)
        self._speeds = {
            "grasp": slow,
            "release": slow,
            "carry": carry,
            "pinched": pinched,
            "place": slow,
            "transit": fast,
            "push": medium,
            "approach": medium,
            "align": slow,
        }
        self.fallback = slow
