"""A state that means the same in every LIBERO scene: the robot, then the things the task's goal names, in order.

The flat ``state`` of a generated episode lists every object of its scene, so its layout is the scene's: libero_10's
ten tasks use eight scenes, with state widths from 29 to 89, and one state-only policy cannot be trained across them.
The goal state instead has fixed slots. Slot ``i`` holds the ``i``-th object the goal names (a region's owner counts:
``basket_1_contain_region`` is the basket), as ``goal{i}_pos`` (3), ``goal{i}_quat`` (4), ``goal{i}_to_eef_pos`` (3)
and ``goal{i}_present`` (1; 0 with zeros elsewhere for an empty slot); ``goal_joints_qpos`` holds the positions of the
joints of the fixtures the goal names (a drawer, a door, a knob), zero-padded. The robot's own keys come first
(:data:`GOAL_STATE_KEYS`). ``tempovla train --state-keys goal`` trains on it; the simulator emits the same keys.

``goal_progress`` (:data:`GOAL_PROGRESS_KEY`, :data:`GOAL_PREDICATE_SLOTS` wide) says which of the goal's predicates
hold now, 1 or 0 in the goal's order, zero-padded: a sub-task indicator for the two-step goals of libero_10 (the
soup is in the basket; the sauce is next). It is what the task's own success check reads, so it is as privileged as
the object poses: a real robot would need a detector or a VLM to supply it. ``--state-keys goal,goal_progress``
trains on both; files made before the simulator emitted it get it from their stored simulator states
(:func:`~tempovla.sim.goal_episodes.with_goal_progress`).

Numpy only (and LIBERO's BDDL parser in :func:`bddl_goal`); the transforms that add these keys to stored episodes
from the simulator are in :mod:`tempovla.sim.goal_episodes`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

#: Objects (slots) and fixture joints the goal state has room for: libero_10's largest goal names four objects
#: (two mugs, two plates) and a cabinet has three drawers.
GOAL_SLOTS = 4
GOAL_JOINT_SLOTS = 3
ROBOT_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
_FIELDS = (("pos", 3), ("quat", 4), ("to_eef_pos", 3), ("present", 1))
GOAL_STATE_KEYS = (
    *ROBOT_KEYS,
    *(f"goal{i}_{name}" for i in range(GOAL_SLOTS) for name, _ in _FIELDS),
    "goal_joints_qpos",
)
#: What ``--state-keys`` accepts for :data:`GOAL_STATE_KEYS`.
GOAL_STATE_PRESET = "goal"
#: The sub-task indicator's key and width: LIBERO's longest goals have two predicates, one slot spare.
GOAL_PROGRESS_KEY = "goal_progress"
GOAL_PREDICATE_SLOTS = 3

_OWNER = re.compile(r"^(.*?_\d+)(?:_|$)")  # "wooden_cabinet_1_top_region" -> "wooden_cabinet_1"


def owner(name: str) -> str:
    """The object or fixture a BDDL name belongs to: the name up to its first ``_<number>`` (itself if it has none)."""
    m = _OWNER.match(name)
    return m.group(1) if m else name


def goal_entities(
    goal: Sequence[Sequence[str]], objects: Sequence[str], joints: Sequence[str]
) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The objects the goal names, in order of first mention, and the joints of the fixtures it names.

    Args:
        goal: the goal predicates, e.g. ``[["in", "mug_1", "microwave_1_heating_region"], ["close", "microwave_1"]]``.
        objects: the scene's movable objects.
        joints: the scene's articulated joints (a joint's name starts with its fixture's: ``microwave_1_microjoint``).

    Raises:
        ValueError: the goal names more objects than :data:`GOAL_SLOTS` or more joints than :data:`GOAL_JOINT_SLOTS`.
    """
    object_set = set(objects)
    found_objects: list[str] = []
    found_joints: list[str] = []
    for predicate in goal:
        for arg in predicate[1:]:
            name = arg if arg in object_set else owner(arg)
            if name in object_set:
                if name not in found_objects:
                    found_objects.append(name)
                continue
            for joint in sorted(joints):  # by name: the simulator's order and a file's sorted keys agree
                if joint.startswith(name + "_") and joint not in found_joints:
                    found_joints.append(joint)
    text = " ".join(f"({' '.join(p)})" for p in goal)
    if len(found_objects) > GOAL_SLOTS:
        raise ValueError(f"the goal {text} names {len(found_objects)} objects; the goal state has {GOAL_SLOTS} slots")
    if len(found_joints) > GOAL_JOINT_SLOTS:
        raise ValueError(
            f"the goal {text} moves {len(found_joints)} joints; the goal state has room for {GOAL_JOINT_SLOTS}"
        )
    return tuple(found_objects), tuple(found_joints)


def goal_slots(obs: Mapping[str, Any], objects: Sequence[str], joints: Sequence[str]) -> dict[str, np.ndarray]:
    """The goal-state keys of one observation (``(3,)``-shaped arrays) or of a demo's (``(T, 3)``), from its
    ``<object>_pos`` / ``_quat`` / ``_to_eef_pos`` and ``<joint>_qpos`` keys (those :class:`~tempovla.sim.env.LiberoEnv`
    emits and generated files store)."""
    lead = np.shape(obs["robot0_eef_pos"])[:-1]  # () for one step, (T,) for a demo
    out: dict[str, np.ndarray] = {}
    for i in range(GOAL_SLOTS):
        name = objects[i] if i < len(objects) else None
        for field, width in _FIELDS:
            key = f"goal{i}_{field}"
            if name is None:
                out[key] = np.zeros((*lead, width))
            elif field == "present":
                out[key] = np.ones((*lead, 1))
            else:
                out[key] = np.asarray(obs[f"{name}_{field}"], dtype=np.float64).reshape(*lead, width)
    qpos = np.zeros((*lead, GOAL_JOINT_SLOTS))
    for j, joint in enumerate(joints):
        qpos[..., j] = np.asarray(obs[f"{joint}_qpos"], dtype=np.float64).reshape(lead)
    out["goal_joints_qpos"] = qpos
    return out


def progress_vector(held: Sequence[bool]) -> np.ndarray | None:
    """The :data:`GOAL_PROGRESS_KEY` vector of one step: ``(GOAL_PREDICATE_SLOTS,)`` float64, 1 where the predicate
    holds; None for a goal with more predicates than slots (no key is emitted; a policy trained on it names it)."""
    if len(held) > GOAL_PREDICATE_SLOTS:
        return None
    out = np.zeros(GOAL_PREDICATE_SLOTS)
    out[: len(held)] = np.asarray(held, dtype=bool)
    return out


def expand_state_keys(keys: Sequence[str]) -> tuple[str, ...]:
    """``("goal",)`` -> :data:`GOAL_STATE_KEYS`; any other keys as given."""
    out: list[str] = []
    for k in keys:
        out.extend(GOAL_STATE_KEYS if k == GOAL_STATE_PRESET else (k,))
    return tuple(out)


def bddl_goal(bddl_file: str) -> list[list[str]]:
    """A task's goal predicates read from its BDDL file with LIBERO's own parser (no simulator built)."""
    from libero.libero.envs.bddl_utils import robosuite_parse_problem

    return [list(map(str, p)) for p in robosuite_parse_problem(bddl_file)["goal_state"]]
