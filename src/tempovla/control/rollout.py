"""Chunked rollouts at a commanded speed.

The loop queries the policy for an H-step chunk at the speed the scheduler picks, executes the first ``execute_steps``
actions (k = 5 in simulation; the paper re-queries every 10 steps on its real robot), and re-queries; the speed can
change at every re-query. The step budget follows one rule (:func:`step_budget`): a fixed speed s < 1 gets
``ceil(B / s)`` (the paper's rule), a fixed s >= 1 and every dynamic schedule the 1x budget B, so a scheduler is never
compared with a 1x row on more steps than that row had. Before the first policy step the episode runs LIBERO's 10
no-op settle steps (:data:`~tempovla.sim.controller.SETTLE_STEPS`, as openpi and LeRobot do); they are not counted.

The loop drives any env with the few methods of :class:`RolloutEnv` (and uses those of :class:`GoalProgressEnv` and
:class:`ControlledRolloutEnv` when it has them); it never imports the simulator.

Per step the loop also measures the controller gap of the paper's Table 6: the distance between the end-effector
motion requested of the OSC_POSE controller (action x 5 cm / 0.5 rad) and the motion realised in that step; for an
env that takes absolute targets (``action_mode == "absolute"``), the distance left to the target.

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

from tempovla.common import check_at_least
from tempovla.control.context import ChunkContext, Scheduler, finger_width, object_position_keys
from tempovla.control.schedulers import FixedScheduler
from tempovla.retime.rotations import quat_to_matrix
from tempovla.sim.controller import SETTLE_STEPS, step_gap, target_gap

#: The step-budget rule, as recorded in results beside each row's budget.
BUDGET_RULE = "fixed s < 1: ceil(B / s); fixed s >= 1 and dynamic schedules: B"


class ChunkPolicy(Protocol):
    """Anything that maps (observation, instruction, speed) to an ``(H, D)`` chunk of actions. One that also has
    ``reset()`` and ``observe(obs)`` is told when an episode begins and shown every observation of it (a policy
    with observation history, :class:`tempovla.policy.adapter.TorchChunkPolicy`)."""

    def __call__(self, obs: Mapping[str, np.ndarray], instruction: str, speed: float) -> np.ndarray: ...


class RolloutEnv(Protocol):
    """What :func:`rollout` needs of an environment (:class:`tempovla.sim.env.LiberoEnv` and
    :class:`tempovla.sim.controller.ControlledEnv` are ones).

    Observations are mappings that carry ``robot0_eef_pos`` ``(3,)`` and ``robot0_eef_quat`` ``(4,)`` (x, y, z, w),
    plus whatever the policy and the scheduler read.
    """

    @property
    def language_instruction(self) -> str:
        """The task's instruction (read only when :func:`rollout` is not given one)."""
        ...

    def reset(self, init_state: np.ndarray, *, settle_steps: int = 0) -> Mapping[str, Any]:
        """Set the stored state, run ``settle_steps`` no-op steps, return the observation (called as
        ``reset(init_state)`` when the rollout's ``settle_steps`` is 0)."""
        ...

    def step(self, action: np.ndarray) -> tuple[Mapping[str, Any], float, bool, Any]:
        """Apply one ``(D,)`` action: ``(obs, reward, done, info)``. An env whose ``renders_on_request`` is True
        also takes ``render=False`` (no camera images in that step's observation): the rollout renders only the
        observation the policy and the scheduler read, a chunk's last."""
        ...

    def check_success(self) -> bool: ...


class GoalProgressEnv(RolloutEnv, Protocol):
    """An env that also says which of its goal's predicates hold (recorded per chunk)."""

    def goal_progress(self) -> tuple[bool, ...]: ...


class ControlledRolloutEnv(RolloutEnv, Protocol):
    """An env run under a controller preset: told the commanded speed of the coming steps, asked the admissible |a|
    (actions beyond it count as clipped) and, optionally, whether its actions are ``"delta"`` or ``"absolute"``
    targets (``action_mode``; ``"delta"`` when absent). Under absolute targets the gap is measured against
    ``eef_pose()`` when the env has it: the pose of the controller's own frame, the one targets are given in."""

    def set_speed(self, speed: float) -> None: ...

    def action_limit(self) -> float: ...

    def eef_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The end effector's position ``(3,)`` and rotation matrix ``(3, 3)`` in the controller's frame."""
        ...


@dataclass(frozen=True)
class RolloutConfig:
    """How an episode is executed.

    Args:
        execute_steps: actions executed per chunk before re-querying (k).
        max_steps: step budget B at 1x.
        scale_budget: apply :func:`step_budget` (a fixed speed s < 1 gets ``ceil(B / s)``); False: B for everything.
        record_path: keep the end-effector path and per-step speeds (for plots and motion trails).
        settle_steps: no-op settle steps after the reset, before the first policy step (not counted); LIBERO's 10
            (:data:`~tempovla.sim.controller.SETTLE_STEPS`) by default.
        trace: keep the record's per-step ``trace``, what :mod:`tempovla.eval.phases` splits into phases.
        trace_objects: the object position keys the trace keeps; empty: every ``*_pos`` key that is not the robot's.
    """

    execute_steps: int = 5
    max_steps: int = 280
    scale_budget: bool = True
    record_path: bool = True
    settle_steps: int = SETTLE_STEPS
    trace: bool = False
    trace_objects: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        check_at_least(self, execute_steps=1, max_steps=1, settle_steps=0)


def quat_gap(action: np.ndarray, pos0, quat0, pos1, quat1, *, action_range: float = 1.0) -> tuple[float, float]:
    """:func:`~tempovla.sim.controller.step_gap` from observed (x, y, z, w) end-effector quaternions."""
    return step_gap(action, pos0, quat_to_matrix(quat0), pos1, quat_to_matrix(quat1), action_range=action_range)


def step_budget(max_steps: int, speed: float | None) -> int:
    """The one budget rule (:data:`BUDGET_RULE`): ``ceil(B / s)`` for a fixed speed ``s < 1``, else ``B``.

    ``speed`` is the fixed commanded speed, or None for a dynamic schedule.
    """
    if speed is not None and speed < 1.0:
        return math.ceil(max_steps / speed - 1e-9)  # 280 / 0.7 is 400.00000000000006 in floating point
    return int(max_steps)


def budget(config: RolloutConfig, scheduler: Scheduler) -> int:
    """The step budget of one episode under ``scheduler`` (:func:`step_budget`; a FixedScheduler is a fixed speed)."""
    if not config.scale_budget:
        return config.max_steps
    return step_budget(config.max_steps, scheduler.value if isinstance(scheduler, FixedScheduler) else None)


def rollout(
    env: RolloutEnv,
    policy: ChunkPolicy,
    init_state: np.ndarray,
    *,
    scheduler: Scheduler,
    config: RolloutConfig = RolloutConfig(),
    instruction: str | None = None,
) -> dict:
    """Run one episode; returns a plain dict (JSON-ready except ``path``, a list of lists).

    ``env`` is a :class:`RolloutEnv` (``goal_progress``, ``set_speed``, ``action_limit``, ``action_mode`` and, for
    absolute targets, ``eef_pose`` are used when it has them). A scheduler with ``bind(policy)`` (one that reads the
    policy itself, :class:`~tempovla.control.uncertainty.UncertaintyScheduler`) is given the episode's policy after
    its ``reset()``.
    """
    instruction = instruction if instruction is not None else env.language_instruction
    scheduler.reset()
    episode = _Episode(env, policy, scheduler, instruction, config, budget(config, scheduler))
    episode.bind_scheduler()
    try:
        episode.run(init_state)
    except Exception as exc:  # noqa: BLE001 - a simulator crash is this episode's failure, not the run's
        episode.error = f"{exc.__class__.__name__}: {exc}".strip()
        episode.error_trace = traceback.format_exc(limit=3)
    return episode.record()


class _Episode:
    """One episode as it runs: the chunk loop in named steps, and everything it measures on the way."""

    def __init__(
        self,
        env: RolloutEnv,
        policy: ChunkPolicy,
        scheduler: Scheduler,
        instruction: str,
        config: RolloutConfig,
        budget: int,
    ) -> None:
        self.env, self.policy, self.scheduler, self.instruction = env, policy, scheduler, instruction
        self.config, self.max_steps = config, budget
        self.chunk_speeds: list[float] = []
        self.step_speeds: list[float] = []
        self.path: list[list[float]] = []
        self.gaps_pos: list[float] = []
        self.gaps_rot: list[float] = []
        self.clipped = self.scheduler_errors = self.step = 0
        #: the actions executed of the last chunk, ``(k, D)`` (None before the first): what a scheduler reads of the
        #: commanded gripper
        self.last_actions: np.ndarray | None = None
        #: the first scheduler failure as one line (type and message): the loop carries on at the fallback speed,
        #: and a count alone would not say why
        self.scheduler_first_error: str | None = None
        self.success = False
        self.error: str | None = None
        self.error_trace: str | None = None
        self.t_policy = self.t_sched = 0.0
        self.t0 = time.perf_counter()
        #: per goal predicate, the step at whose chunk end it was first seen to hold (None: never); an env without
        #: ``goal_progress`` records none
        self.goal_first_step: list[int | None] | None = None
        self.goal_final: tuple[bool, ...] | None = None
        self.goal_initial: tuple[bool, ...] | None = None
        self.trace = _Trace(config.trace_objects) if config.trace else None

    def bind_scheduler(self) -> None:
        """Give a scheduler that reads the policy (``bind``) this episode's policy; a failure is a scheduler fault."""
        if hasattr(self.scheduler, "bind"):
            try:
                self.scheduler.bind(self.policy)
            except Exception as exc:  # noqa: BLE001 - a failing scheduler must never stop the robot loop
                self.scheduler_fault(exc)

    def scheduler_fault(self, exc: Exception) -> None:
        self.scheduler_errors += 1
        if self.scheduler_first_error is None:
            self.scheduler_first_error = f"{type(exc).__name__}: {exc}"

    def run(self, init_state: np.ndarray) -> None:
        settle = self.config.settle_steps
        obs = self.env.reset(init_state, settle_steps=settle) if settle else self.env.reset(init_state)
        if hasattr(self.policy, "reset"):
            self.policy.reset()
        self.observe(obs)
        self.record_pose(obs)
        if self.trace is not None:
            self.trace.start(self.env, obs)
        if hasattr(self.env, "goal_progress"):
            # what already holds before the first action (libero_10 task 8's stove starts on): not progress
            self.goal_initial = tuple(self.env.goal_progress())
        while self.step < self.max_steps and not self.success:
            speed = self.choose_speed(obs)
            tp = time.perf_counter()
            chunk = np.asarray(self.policy(obs, self.instruction, speed), dtype=np.float64)
            self.t_policy += time.perf_counter() - tp
            self.chunk_speeds.append(speed)
            obs = self.execute(chunk, obs, speed)
            self.record_progress()

    def record_progress(self) -> None:
        """Which goal predicates hold at this chunk's end (checked per chunk, not per step: it costs a predicate
        evaluation each), and the first step each was seen to hold."""
        if not hasattr(self.env, "goal_progress"):
            return
        held = tuple(self.env.goal_progress())
        if self.goal_first_step is None:
            self.goal_first_step = [None] * len(held)
        for i, h in enumerate(held):
            if h and self.goal_first_step[i] is None:
                self.goal_first_step[i] = self.step
        self.goal_final = held

    def choose_speed(self, obs: Mapping[str, Any]) -> float:
        """The scheduler's speed for the next chunk, or its fallback when it fails (counted): never a crash."""
        ts = time.perf_counter()
        try:
            context = ChunkContext(
                self.step, len(self.chunk_speeds), obs, self.instruction, tuple(self.chunk_speeds), self.last_actions
            )
            speed = float(self.scheduler.speed(context))
            if not (speed > 0 and math.isfinite(speed)):
                raise ValueError(f"scheduler returned speed {speed!r}")
        except Exception as exc:  # noqa: BLE001 - a failing scheduler must never stop the robot loop
            self.scheduler_fault(exc)
            speed = float(self.scheduler.fallback)
        self.t_sched += time.perf_counter() - ts
        return speed

    def execute(self, chunk: np.ndarray, obs: Mapping[str, Any], speed: float) -> Mapping[str, Any]:
        """Execute the chunk's first k actions (fewer at success or the budget), measuring each step; the last obs."""
        env: Any = self.env
        if hasattr(env, "set_speed"):  # a speed-matched controller preset follows the commanded speed
            env.set_speed(speed)
        if hasattr(env, "plan_targets"):  # a look-ahead tracking preset leads each target along the chunk
            env.plan_targets(chunk)
        limit = env.action_limit() if hasattr(env, "action_limit") else 1.0
        absolute = getattr(env, "action_mode", "delta") == "absolute"
        start = self.step
        executed = chunk[: self.config.execute_steps]
        on_request = getattr(env, "renders_on_request", False) is True
        for i, action in enumerate(executed):
            self.clipped += int(np.sum(np.abs(action[:6]) > limit))
            pos0, quat0 = np.asarray(obs["robot0_eef_pos"], float), np.asarray(obs["robot0_eef_quat"], float)
            # only the chunk's last observation is read by the policy and the scheduler: the cameras render there
            obs, _, _, _ = env.step(action, render=i == len(executed) - 1) if on_request else env.step(action)
            self.step += 1
            self.observe(obs)
            pos1, quat1 = np.asarray(obs["robot0_eef_pos"], float), np.asarray(obs["robot0_eef_quat"], float)
            if absolute:  # a target is a pose of the controller's frame, which eef_pose reports (the obs quat is the
                # hand body's, turned from it)
                reached = env.eef_pose() if hasattr(env, "eef_pose") else (pos1, quat_to_matrix(quat1))
                g_pos, g_rot = target_gap(action, *reached)
            else:
                g_pos, g_rot = quat_gap(action, pos0, quat0, pos1, quat1, action_range=limit)
            self.gaps_pos.append(g_pos)
            self.gaps_rot.append(g_rot)
            self.step_speeds.append(speed)
            self.record_pose(obs)
            if self.trace is not None:
                self.trace.add(env, obs, action, g_pos)
            if env.check_success():
                self.success = True
                break
            if self.step >= self.max_steps:
                break
        self.last_actions = chunk[: self.step - start]
        return obs

    def observe(self, obs: Mapping[str, Any]) -> None:
        if hasattr(self.policy, "observe"):
            self.policy.observe(obs)

    def record_pose(self, obs: Mapping[str, Any]) -> None:
        if self.config.record_path:
            self.path.append(np.asarray(obs["robot0_eef_pos"], float).tolist())

    def record(self) -> dict:
        """The episode's plain-dict record."""
        n = len(self.gaps_pos)
        out = {
            "success": bool(self.success),
            "steps": self.step,
            "budget": self.max_steps,
            "chunk_speeds": self.chunk_speeds,
            "mean_speed": float(np.mean(self.step_speeds)) if self.step_speeds else None,
            "controller_gap_pos": float(np.mean(self.gaps_pos)) if n else None,
            "controller_gap_rot": float(np.mean(self.gaps_rot)) if n else None,
            "clipped_fraction": self.clipped / (6 * n) if n else 0.0,
            "wall_s": time.perf_counter() - self.t0,
            "policy_s": self.t_policy,
            "scheduler_s": self.t_sched,
            "scheduler_errors": self.scheduler_errors,
            "scheduler_first_error": self.scheduler_first_error,
            "scheduler": self.scheduler.stats(),
            "error": self.error,
        }
        if self.goal_final is not None:
            out["goal_final"] = list(self.goal_final)
            out["goal_first_step"] = self.goal_first_step
            out["goal_initial"] = list(self.goal_initial) if self.goal_initial is not None else None
        if self.error_trace:
            out["error_trace"] = self.error_trace
        if self.config.record_path:
            out["path"] = self.path
            out["step_speeds"] = self.step_speeds
        if self.trace is not None:
            out["trace"] = self.trace.record(self.step_speeds)
        return out


class _Trace:
    """What an episode did at every step, for the phase split of :mod:`tempovla.eval.phases`.

    States (``eef``, ``width``, ``objects``, ``sim_time``) have one entry more than the steps: the first is the
    state before the first action. ``sim_time`` is the simulator's clock since that state (s), so a policy step that
    runs more controller sub-steps is counted by the time it takes; it is absent for an env without ``sim_time()``.
    """

    def __init__(self, objects: tuple[str, ...]) -> None:
        self.objects = objects
        self.eef: list[list[float]] = []
        self.width: list[float] = []
        self.positions: dict[str, list[list[float]]] = {}
        self.command: list[float] = []
        self.gap: list[float] = []
        self.clock: list[float] | None = None
        self.t0 = 0.0

    def start(self, env: Any, obs: Mapping[str, Any]) -> None:
        if not self.objects:
            self.objects = object_position_keys(obs)
        self.positions = {k: [] for k in self.objects}
        if hasattr(env, "sim_time"):
            self.t0, self.clock = float(env.sim_time()), []
        self._state(env, obs)

    def _state(self, env: Any, obs: Mapping[str, Any]) -> None:
        self.eef.append(np.asarray(obs["robot0_eef_pos"], float).tolist())
        self.width.append(finger_width(obs) if "robot0_gripper_qpos" in obs else float("nan"))
        for k in self.objects:
            self.positions[k].append(np.asarray(obs[k], float).tolist())
        if self.clock is not None:
            self.clock.append(float(env.sim_time()) - self.t0)

    def add(self, env: Any, obs: Mapping[str, Any], action: np.ndarray, gap_pos: float) -> None:
        self._state(env, obs)
        self.command.append(float(action[-1]))
        self.gap.append(float(gap_pos))

    def record(self, step_speeds: list[float]) -> dict:
        out = {
            "eef": self.eef,
            "width": self.width,
            "objects": self.positions,
            "command": self.command,
            "gap_pos": self.gap,
            "speed": list(step_speeds),
        }
        if self.clock is not None:
            out["sim_time"] = self.clock
        return out
