"""What every scheduler shares: the chunk boundary it is asked at (:class:`ChunkContext`), the protocol it answers
(:class:`Scheduler`), and the finger-width rules of the schedulers that read the robot's state.

The schedulers' modules (:mod:`tempovla.control.schedulers`, ``safe_speed``, ``uncertainty``, ``vlm``) import from
here, so that :func:`~tempovla.control.schedulers.make_scheduler` can import each of them without a circle.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np

#: The finger-width rules the state-reading schedulers share (m; the width is the sum of ``|robot0_gripper_qpos|``):
#: a width that changed by more than GRIP_EPS between chunk boundaries is a gripper in motion (grasping, releasing);
#: fingers narrower than OPEN_WIDTH are closed or closing on something; narrower than PINCHED_WIDTH, on a rim or a
#: neck (a bowl, a bottle: the experts' weak-grip line), the hold a fast carry loses.
GRIP_EPS = 0.002
OPEN_WIDTH = 0.07
PINCHED_WIDTH = 0.02


def finger_width(obs: Mapping[str, np.ndarray]) -> float:
    """The gripper's opening (m): the sum of ``|robot0_gripper_qpos|`` (about 0.08 open, 0 closed on nothing)."""
    return float(np.sum(np.abs(obs["robot0_gripper_qpos"])))


def fingers_moved(width: float, last: float | None, eps: float = GRIP_EPS) -> bool:
    """Whether the fingers moved by more than ``eps`` since the ``last`` width (False at an episode's first look)."""
    return last is not None and abs(width - last) > eps


def object_position_keys(obs: Mapping[str, np.ndarray]) -> tuple[str, ...]:
    """Every absolute object position an observation holds: the ``*_pos`` keys that are not the robot's."""
    return tuple(k for k in obs if k.endswith("_pos") and not k.startswith("robot") and not k.endswith("_to_eef_pos"))


@dataclass(frozen=True)
class ChunkContext:
    """What a scheduler sees at a chunk boundary.

    Attributes:
        step: environment steps executed so far in the episode.
        chunk: index of the chunk about to be predicted.
        obs: the current observation (``state``, raw keys, camera images when rendered).
        instruction: the task's language instruction.
        history: the speeds of the chunks executed so far.
        last_actions: the actions executed of the last chunk, ``(k, D)`` (the gripper command last); None before the
            first chunk.
    """

    step: int
    chunk: int
    obs: Mapping[str, np.ndarray]
    instruction: str
    history: tuple[float, ...] = ()
    last_actions: np.ndarray | None = None


class Scheduler(Protocol):
    name: str
    fallback: float

    def speed(self, ctx: ChunkContext) -> float: ...

    def min_speed(self) -> float:
        """The slowest speed this scheduler can choose (reported; the step budget no longer depends on it)."""
        ...

    def reset(self) -> None: ...

    def stats(self) -> dict: ...
