"""One expert episode from a given initial state: settle, plan from the goal predicates, run the skills, record."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tempovla.expert.pace import HUMAN_PACE, PaceConfig
from tempovla.expert.primitives import SUCCESS_HOLD, THROWN, THROWN_REASON, OutOfSteps, TaskDone
from tempovla.expert.scene import goal_predicates
from tempovla.expert.skills import SkillExpert
from tempovla.sim.env import SETTLE_ACTION, SETTLE_STEPS, LiberoEnv


@dataclass(frozen=True)
class ExpertResult:
    """One expert episode: ``actions (T, 7)``, per-step observations, MuJoCo ``states (T, S)``, success."""

    actions: np.ndarray
    obs: list[dict[str, np.ndarray]]
    states: np.ndarray
    rewards: np.ndarray
    success: bool
    reason: str = ""


def _object_xy(env: LiberoEnv) -> dict[str, np.ndarray]:
    """Each movable object's horizontal position now."""
    return {name: np.array(env.sim.data.body_xpos[env.raw.obj_body_id[name]][:2]) for name in env.raw.objects_dict}


def run_expert(
    env: LiberoEnv,
    init_state: np.ndarray,
    rng: np.random.Generator,
    *,
    pace: PaceConfig = HUMAN_PACE,
    max_steps: int = 600,
    settle_steps: int = SETTLE_STEPS,
    success_hold: int = SUCCESS_HOLD,
) -> ExpertResult:
    """Reset ``env`` to ``init_state``, let it settle, and record one human-paced expert demonstration.

    Args:
        env: the task's environment.
        init_state: MuJoCo state to start from (a freshly sampled placement, or one of the task's fixed states).
        rng: the episode's generator; the demonstration is a pure function of it and ``init_state``.
        pace: pacing distribution.
        max_steps: hard cap on the episode length.
        settle_steps: LIBERO's no-op settle steps before recording starts (as its evaluation runs them before the
            policy's first step); ``states[0]`` is the state after them.
        success_hold: recording ends once the goal has held this many steps past its first success
            (:data:`SUCCESS_HOLD`; 0: at the first successful step).

    Returns:
        The recorded episode; ``success`` tells whether the task's goal held at the end. A failed attempt whose
        placement threw an object more than :data:`THROWN` sideways during the settle steps has the reason
        :data:`THROWN_REASON` (the expert still tried: a bowl thrown onto the table can still be picked).
    """

    # the settle steps one by one (what ``reset(init_state, settle_steps=n)`` runs, bit for bit), to see whether the
    # placement itself threw an object before the expert's first action
    obs = env.reset(init_state)
    before = _object_xy(env)
    for _ in range(settle_steps):
        obs, _, _, _ = env.step(np.asarray(SETTLE_ACTION))
    moved = {name: float(np.linalg.norm(xy - before[name])) for name, xy in _object_xy(env).items()}
    thrown = max(moved.values(), default=0.0) > THROWN
    expert = SkillExpert(env, rng, pace=pace, max_steps=max_steps, success_hold=success_hold)
    expert.obs = obs
    reason = ""
    try:
        expert.run(goal_predicates(env))
    except TaskDone:
        pass
    except OutOfSteps:
        reason = "step budget"
    success = env.check_success()
    if thrown and not success:
        reason = THROWN_REASON  # the attempt never had its scene: not the expert's failure
    rec = expert.rec
    n = len(rec.actions)
    return ExpertResult(
        actions=np.asarray(rec.actions, dtype=np.float64).reshape(n, 7),
        obs=rec.obs,
        states=np.asarray(rec.states, dtype=np.float64),
        rewards=np.asarray(rec.rewards, dtype=np.float64),
        success=bool(success),
        reason=reason if not success else "",
    )
