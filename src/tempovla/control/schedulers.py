"""Speed schedulers: who picks the speed of the next action chunk.

A scheduler is asked once per chunk boundary, ``speed(ctx) -> float``. It must never raise into the rollout loop: the
rollout wraps every call and falls back to the scheduler's ``fallback`` speed, counting the fault (a robot must not
stop because a planner failed).

Specs accepted by :func:`make_scheduler` (and ``--scheduler`` on the command line):

==========================  ========================================================================================
``fixed:1.25``              one speed for the whole episode
``piecewise:0-40:1.5,40-:0.75``  by environment step: ``start-end:speed``, the last range open-ended
``phase``                   rule-based phase awareness from the state: fast in free space, slow near contact;
                            ``phase:fast=2,medium=1.25,slow=0.75`` sets its speeds (``carry`` / ``pinched``: a
                            held object's; ``far`` / ``near``: the distances, m)
``safe``                    free space fast, contact slow, from the robot's own state only (no object poses):
                            ``safe:fast=3,slow=1`` (:mod:`tempovla.control.safe_speed`)
``uncertainty``             slow where K flow-matching samples of the next chunk disagree:
                            ``uncertainty:k=4,fast=2`` (:mod:`tempovla.control.uncertainty`)
``vlm``                     a vision-language model over an OpenAI-compatible API (:mod:`tempovla.control.vlm`)
==========================  ========================================================================================

A scheduler that reads the policy itself (``uncertainty``, and ``safe`` for the policy's speed range) has
``bind(policy)``, which the rollout calls at every episode's start, after ``reset()``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from tempovla.common import check_speed, did_you_mean, format_speed
from tempovla.control.context import (
    GRIP_EPS,
    OPEN_WIDTH,
    PINCHED_WIDTH,
    ChunkContext,
    Scheduler,
    finger_width,
    fingers_moved,
    object_position_keys,
)

SCHEDULER_KINDS = ("fixed", "piecewise", "phase", "safe", "uncertainty", "vlm")


@dataclass
class FixedScheduler:
    """The same speed for every chunk."""

    value: float
    name: str = ""

    def __post_init__(self) -> None:
        self.value = check_speed(self.value, "fixed scheduler speed")
        self.name = self.name or f"fixed:{format_speed(self.value)}"
        self.fallback = self.value

    def speed(self, ctx: ChunkContext) -> float:
        return self.value

    def min_speed(self) -> float:
        return self.value

    def reset(self) -> None:
        pass

    def stats(self) -> dict:
        return {}


@dataclass
class PiecewiseScheduler:
    """Speed by environment step: ``pieces`` are ``(start, end or None, speed)`` covering ``[0, inf)`` in order."""

    pieces: tuple[tuple[int, int | None, float], ...]
    name: str = "piecewise"

    def __post_init__(self) -> None:
        if not self.pieces:
            raise ValueError("a piecewise schedule needs at least one range")
        expect = 0
        for i, (start, end, value) in enumerate(self.pieces):
            if start != expect:
                raise ValueError(f"piecewise range {i} starts at step {start}, expected {expect} (ranges must tile)")
            if end is None and i != len(self.pieces) - 1:
                raise ValueError(f"only the last piecewise range may be open-ended, range {i} is")
            if end is not None and end <= start:
                raise ValueError(f"piecewise range {start}-{end} is empty")
            check_speed(value, f"speed of range {start}-{end if end is not None else ''}")
            expect = end if end is not None else -1
        if self.pieces[-1][1] is not None:
            raise ValueError("the last piecewise range must be open-ended, e.g. '40-:0.75'")
        self.fallback = self.pieces[-1][2]

    def speed(self, ctx: ChunkContext) -> float:
        for start, end, value in self.pieces:
            if end is None or start <= ctx.step < end:
                return value
        return self.fallback

    def min_speed(self) -> float:
        return min(v for _, _, v in self.pieces)

    def reset(self) -> None:
        pass

    def stats(self) -> dict:
        return {}


@dataclass
class PhaseScheduler:
    """Fast in free-space transit, slow near contact, from the state vector alone.

    The end-effector's distance to the nearest object of interest decides the tier: beyond ``far`` metres ``fast``,
    within ``near`` metres ``slow``, in between ``medium``. A gripper that is opening or closing (its finger width
    changed by more than ``grip_eps`` since the last chunk) within ``far`` of an object gets ``slow``: that is the
    moment of contact. In free space it is not (a policy opens its fingers on the way to the first grasp, and
    slowing the whole transit for it cost about a tenth of the speed-up).
    An object the closed gripper holds (the nearest one, within ``near`` of the hand while the fingers are narrower
    than ``open_width``) is not an obstacle: it travels with the hand, so carrying it to the target is transit, at
    ``carry`` (``fast`` unless set), or at ``pinched`` when the fingers are narrower than ``pinched_width``: an object
    pinched that thin is held by a rim or a neck (a bowl, a bottle), and carried fast it is where a policy loses
    (libero_spatial's bowls at 2x: docs/RESULTS.md); ``carry`` unless set.

    Args:
        object_keys: observation keys of the positions to watch (e.g. ``["alphabet_soup_1_pos", "basket_1_pos"]``);
            empty means every absolute ``*_pos`` key except the robot's.
    """

    fast: float = 1.5
    medium: float = 1.0
    slow: float = 0.75
    far: float = 0.15
    near: float = 0.07
    grip_eps: float = GRIP_EPS
    open_width: float = OPEN_WIDTH
    carry: float | None = None
    pinched: float | None = None
    pinched_width: float = PINCHED_WIDTH
    object_keys: tuple[str, ...] = ()
    name: str = "phase"
    _last_grip: float | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.carry is None:
            self.carry = self.fast
        if self.pinched is None:
            self.pinched = self.carry
        for what in ("fast", "medium", "slow", "carry", "pinched"):
            check_speed(getattr(self, what), f"phase scheduler {what} speed")
        if not 0 < self.pinched_width <= self.open_width:
            raise ValueError(
                f"phase scheduler needs 0 < pinched_width <= open_width, got pinched_width={self.pinched_width}, "
                f"open_width={self.open_width}"
            )
        if not 0 < self.near < self.far:
            raise ValueError(f"phase scheduler needs 0 < near < far, got near={self.near}, far={self.far}")
        self.fallback = self.medium

    def speed(self, ctx: ChunkContext) -> float:
        obs = ctx.obs
        eef = np.asarray(obs["robot0_eef_pos"], dtype=np.float64)
        grip = finger_width(obs)
        moving_grip = fingers_moved(grip, self._last_grip, self.grip_eps)
        self._last_grip = grip
        keys = self.object_keys or object_position_keys(obs)
        if not keys:
            return self.medium
        dists = [float(np.linalg.norm(np.asarray(obs[k], dtype=np.float64) - eef)) for k in keys]
        if moving_grip and min(dists) <= self.far:  # grasping or releasing (the held object counts)
            return self.slow
        if grip < self.open_width and min(dists) <= self.near:  # the nearest object is in the hand
            dists.remove(min(dists))
        held = len(dists) < len(keys)
        carry = self.pinched if grip < self.pinched_width else self.carry
        if not dists:  # only the held object is near: carrying it
            return carry
        dist = min(dists)
        if dist <= self.near:
            return self.slow
        if dist > self.far:
            return carry if held else self.fast
        return self.medium

    def min_speed(self) -> float:
        return min(self.fast, self.medium, self.slow, self.carry, self.pinched)

    def reset(self) -> None:
        self._last_grip = None

    def stats(self) -> dict:
        return {}


def parse_piecewise(text: str) -> PiecewiseScheduler:
    """``"0-40:1.5,40-:0.75"`` -> a :class:`PiecewiseScheduler`."""
    pieces = []
    for token in text.split(","):
        try:
            span, value = token.strip().split(":")
            start_text, end_text = span.split("-")
            pieces.append((int(start_text), int(end_text) if end_text else None, float(value)))
        except ValueError:
            raise ValueError(
                f"bad piecewise range {token!r} in {text!r}: expected 'start-end:speed' or 'start-:speed'"
            ) from None
    return PiecewiseScheduler(tuple(pieces), name=f"piecewise:{text}")


#: Options of ``phase:key=value,...``.
PHASE_OPTIONS = ("fast", "medium", "slow", "carry", "pinched", "far", "near")


def parse_options(text: str, spec: str, kind: str, keys: Sequence[str], example: str) -> dict[str, float]:
    """``"fast=2.5,slow=1"`` -> ``{"fast": 2.5, "slow": 1.0}`` for a ``kind:key=value,...`` spec; a key not among
    ``keys`` and a bad number are named, with ``example``."""
    options: dict[str, float] = {}
    for token in filter(None, (t.strip() for t in text.split(","))):
        key, sep, value = token.partition("=")
        if not sep or key not in keys:
            raise ValueError(
                f"bad {kind} option {token!r} in scheduler {spec!r}: expected key=value with key one of "
                f"{', '.join(keys)}, e.g. {example!r}"
            )
        try:
            options[key] = float(value)
        except ValueError:
            raise ValueError(f"bad number {value!r} for {kind} option {key!r} in scheduler {spec!r}") from None
    return options


def parse_phase_options(text: str, spec: str) -> dict[str, float]:
    """``"fast=2.5,medium=1.5,slow=1"`` -> ``{"fast": 2.5, ...}``; unknown keys and bad numbers are named."""
    return parse_options(text, spec, "phase", PHASE_OPTIONS, "phase:fast=2,medium=1.25,slow=0.75")


def make_scheduler(spec: str, *, object_keys: Sequence[str] = (), **vlm_options) -> Scheduler:
    """Build a scheduler from its spec string (see the module docstring)."""
    kind, _, arg = spec.partition(":")
    if kind == "fixed":
        try:
            value = float(arg)
        except ValueError:
            raise ValueError(f"bad fixed speed {arg!r} in scheduler {spec!r}: expected e.g. 'fixed:1.25'") from None
        return FixedScheduler(value)
    if kind == "piecewise":
        return parse_piecewise(arg)
    if kind == "phase":
        return PhaseScheduler(object_keys=tuple(object_keys), name=spec, **parse_phase_options(arg, spec))
    if kind == "safe":
        from tempovla.control.safe_speed import SAFE_OPTIONS, SafeSpeedScheduler

        example = "safe:fast=3,slow=1"
        return SafeSpeedScheduler(name=spec, **parse_options(arg, spec, kind, SAFE_OPTIONS, example))
    if kind == "uncertainty":
        from tempovla.control.uncertainty import UNCERTAINTY_OPTIONS, UncertaintyScheduler

        options = parse_options(arg, spec, kind, UNCERTAINTY_OPTIONS, "uncertainty:k=4,fast=2,slow=1")
        return UncertaintyScheduler(name=spec, **options)
    if kind == "vlm":
        from tempovla.control.vlm import VLMScheduler

        return VLMScheduler(**vlm_options)
    hint = did_you_mean(kind, SCHEDULER_KINDS)
    raise ValueError(
        f"unknown scheduler {spec!r}{hint}; expected one of fixed:S, piecewise:RANGES, phase, safe, uncertainty, vlm"
    )
