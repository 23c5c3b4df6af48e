"""Chunked rollouts at a commanded speed.

The loop queries the policy for an H-step chunk at the speed the scheduler picks, executes the first ``execute_steps``
actions (k = 5 in simulation; the paper re-queries every 10 steps on its real robot), and re-queries; the speed can
change at every re-query. The step budget is raised by 1 / speed for slow speeds (as the paper does; a speed above 1x
keeps the 1x budget): with a scheduler, by 1 / its slowest speed.

Per step the loop also measures the controller gap of the paper's Table 6: the distance between the end-effector
motion requested of the OSC_POSE controller (action x 5 cm / 0.5 rad) and the motion realised in that step.

Nothing a scheduler does can crash the loop: an exception is counted and the scheduler's fallback speed is used.
A simulator error ends the episode as a failure with its reason.
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from tempovla.control.schedulers import ChunkContext, Scheduler
from tempovla.retime.rotations import quat_to_matrix
from tempovla.sim.controller import step_gap


class ChunkPolicy(Protocol):
    """Anything that maps (observation, instruction, speed) to an ``(H, D)`` chunk of actions."""

    def __call__(self, obs: Mapping[str, np.ndarray], instruction: str, speed: float) -> np.ndarray: ...


@dataclass(frozen=True)
class RolloutConfig:
    """How an episode is executed.

    Args:
        execute_steps: actions executed per chunk before re-querying (k).
        max_steps: step budget at 1x.
        scale_budget: raise the budget to ``max_steps / slowest speed``.
        record_path: keep the end-effector path and per-step speeds (for plots and motion trails).
    """

    execute_steps: int = 5
    max_steps: int = 280
    scale_budget: bool = True
    record_path: bool = True

    def __post_init__(self) -> None:
        if self.execute_steps < 1:
            raise ValueError(f"execute_steps must be >= 1, got {self.execute_steps}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")


def quat_gap(action: np.ndarray, pos0, quat0, pos1, quat1, *, action_range: float = 1.0) -> tuple[float, float]:
    """:func:`~tempovla.sim.controller.step_gap` from observed (x, y, z, w) end-effector quaternions."""
    return step_gap(action, pos0, quat_to_matrix(quat0), pos1, quat_to_matrix(quat1), action_range=action_range)


def budget(config: RolloutConfig, scheduler: Scheduler) -> int:
    return math.ceil(config.max_steps / min(1.0, scheduler.min_speed())) if config.scale_budget else config.max_steps


def rollout(
    env: Any,
    policy: ChunkPolicy,
    init_state: np.ndarray,
    *,
    scheduler: Scheduler,
    config: RolloutConfig = RolloutConfig(),
    instruction: str | None = None,
) -> dict:
    """Run one episode; returns a plain dict (JSON-ready except ``path``, a list of lists).

    ``env`` needs ``reset(init_state) -> obs``, ``step(action) -> (obs, reward, done, info)``, ``check_success()`` and
    ``language_instruction``; observations carry ``robot0_eef_pos`` and ``robot0_eef_quat``.
    """
    instruction = instruction if instruction is not None else env.language_instruction
    scheduler.reset()
    max_steps = budget(config, scheduler)
    chunk_speeds: list[float] = []
    step_speeds: list[float] = []
    path: list[list[float]] = []
    gaps_pos: list[float] = []
    gaps_rot: list[float] = []
    clipped = 0
    scheduler_errors = 0
    success = False
    error = None
    t_policy = t_sched = 0.0
    t0 = time.perf_counter()
    step = 0
    try:
        obs = env.reset(init_state)
        if config.record_path:
            path.append(np.asarray(obs["robot0_eef_pos"], float).tolist())
        while step < max_steps and not success:
            ts = time.perf_counter()
            try:
                speed = float(
                    scheduler.speed(ChunkContext(step, len(chunk_speeds), obs, instruction, tuple(chunk_speeds)))
                )
                if not (speed > 0 and math.isfinite(speed)):
                    raise ValueError(f"scheduler returned speed {speed!r}")
            except Exception:  # noqa: BLE001 - a failing scheduler must never stop the robot loop
                scheduler_errors += 1
                speed = float(scheduler.fallback)
            t_sched += time.perf_counter() - ts
            tp = time.perf_counter()
            chunk = np.asarray(policy(obs, instruction, speed), dtype=np.float64)
            t_policy += time.perf_counter() - tp
            chunk_speeds.append(speed)
            if hasattr(env, "set_speed"):  # a speed-matched controller preset follows the commanded speed
                env.set_speed(speed)
            limit = env.action_limit() if hasattr(env, "action_limit") else 1.0
            for action in chunk[: config.execute_steps]:
                clipped += int(np.sum(np.abs(action[:6]) > limit))
                pos0, quat0 = np.asarray(obs["robot0_eef_pos"], float), np.asarray(obs["robot0_eef_quat"], float)
                obs, _, _, _ = env.step(action)
                step += 1
                g_pos, g_rot = quat_gap(
                    action,
                    pos0,
                    quat0,
                    np.asarray(obs["robot0_eef_pos"], float),
                    np.asarray(obs["robot0_eef_quat"], float),
                    action_range=limit,
                )
                gaps_pos.append(g_pos)
                gaps_rot.append(g_rot)
                step_speeds.append(speed)
                if config.record_path:
                    path.append(np.asarray(obs["robot0_eef_pos"], float).tolist())
                if env.check_success():
                    success = True
                    break
                if step >= max_steps:
                    break
    except Exception as exc:  # noqa: BLE001 - a simulator crash is this episode's failure, not the run's
        error = f"{exc.__class__.__name__}: {exc}".strip()
        error_trace = traceback.format_exc(limit=3)
    else:
        error_trace = None
    out = {
        "success": bool(success),
        "steps": step,
        "budget": max_steps,
        "chunk_speeds": chunk_speeds,
        "mean_speed": float(np.mean(step_speeds)) if step_speeds else None,
        "controller_gap_pos": float(np.mean(gaps_pos)) if gaps_pos else None,
        "controller_gap_rot": float(np.mean(gaps_rot)) if gaps_rot else None,
        "clipped_fraction": clipped / (6 * len(gaps_pos)) if gaps_pos else 0.0,
        "wall_s": time.perf_counter() - t0,
        "policy_s": t_policy,
        "scheduler_s": t_sched,
        "scheduler_errors": scheduler_errors,
        "scheduler": scheduler.stats(),
        "error": error,
    }
    if error_trace:
        out["error_trace"] = error_trace
    if config.record_path:
        out["path"] = path
        out["step_speeds"] = step_speeds
    return out
