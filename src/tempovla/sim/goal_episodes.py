"""The goal state and goal progress added to stored episodes (files generated before the simulator emitted them):
episodes in, episodes out, read from the task's BDDL file and simulator (:mod:`tempovla.sim.goal_state` defines the
keys)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from tempovla.sim.env import make_env, task_info
from tempovla.sim.goal_state import (
    GOAL_PREDICATE_SLOTS,
    GOAL_PROGRESS_KEY,
    bddl_goal,
    goal_entities,
    goal_slots,
    progress_vector,
)


def with_goal_progress(episodes: Sequence[Any]) -> list[Any]:
    """Episodes with :data:`GOAL_PROGRESS_KEY` added to their observations, from their stored simulator states:
    each state is set in the task's simulator and the goal's predicates are evaluated there (about 0.2 ms a state).
    Episodes that already have the key are returned as they are; one without states or a LIBERO task is a one-line
    ``ValueError``."""
    envs: dict[tuple[str, int], Any] = {}
    out = []
    try:
        for ep in episodes:
            if GOAL_PROGRESS_KEY in ep.obs:
                out.append(ep)
                continue
            attrs = getattr(ep, "attrs", {}) or {}
            if "suite" not in attrs or "task_index" not in attrs:
                raise ValueError(f"episode {ep.name!r} names no LIBERO task (suite, task_index attributes)")
            if ep.states is None:
                raise ValueError(f"episode {ep.name!r} has no simulator states to read its goal progress from")
            task = (str(attrs["suite"]), int(attrs["task_index"]))
            if task not in envs:
                envs[task] = make_env(*task)
            env = envs[task]
            if len(env.goal_predicates) > GOAL_PREDICATE_SLOTS:
                raise ValueError(
                    f"episode {ep.name!r}: its goal has {len(env.goal_predicates)} predicates, "
                    f"goal_progress has {GOAL_PREDICATE_SLOTS} slots"
                )
            rows = []
            for state in ep.states:
                env.sim.set_state_from_flattened(state)
                env.sim.forward()
                rows.append(progress_vector(env.goal_progress()))
            progress = np.array(rows).reshape(-1, GOAL_PREDICATE_SLOTS)
            out.append(dataclasses.replace(ep, obs={**ep.obs, GOAL_PROGRESS_KEY: progress}))
    finally:
        for env in envs.values():
            env.close()
    return out


def with_goal_slots(episodes: Sequence[Any]) -> list[Any]:
    """Episodes of ``tempovla generate`` files with the goal-state keys added to their observations (files made
    before the simulator emitted them). The task's goal is read from its BDDL file (``suite`` and ``task_index``
    attributes); objects and joints from the stored ``<object>_to_eef_pos`` and ``<joint>_qpos`` keys. Episodes
    that already have the keys are returned as they are; one without a LIBERO task is a one-line ``ValueError``."""
    goals: dict[tuple[str, int], list[list[str]]] = {}
    out = []
    for ep in episodes:
        obs = dict(ep.obs)
        if "goal_joints_qpos" in obs:
            out.append(ep)
            continue
        attrs = getattr(ep, "attrs", {}) or {}
        if "suite" not in attrs or "task_index" not in attrs:
            raise ValueError(
                f"episode {ep.name!r} names no LIBERO task (suite, task_index attributes): the goal state needs one"
            )
        task = (str(attrs["suite"]), int(attrs["task_index"]))
        if task not in goals:
            goals[task] = bddl_goal(task_info(*task).bddl_file)
        objects = [k[: -len("_to_eef_pos")] for k in sorted(obs) if k.endswith("_to_eef_pos")]
        joints = [k[: -len("_qpos")] for k in sorted(obs) if k.endswith("_qpos") and k != "robot0_gripper_qpos"]
        names, moved = goal_entities(goals[task], objects, joints)
        obs.update(goal_slots(obs, names, moved))
        out.append(dataclasses.replace(ep, obs=obs))
    return out
