"""Controller co-tuning for high speeds (beyond the paper: its Future Directions).

The paper's realised speed saturates near 1.6x however fast the policy is told to go, because the fixed OSC_POSE
controller at 20 Hz cannot realise large per-step targets in one control interval. This module changes only the
execution side (the policy and its training data are untouched) with five knobs, each off by default and always
reported in results:

* ``substeps``: each policy action is executed as ``n`` controller steps at ``n x 20`` Hz, each requesting ``1/n`` of
  it (the 25 simulation steps of a policy step are split as evenly as possible).
* ``speed_matched``: at commanded speed ``s``, ``round(s)`` sub-steps and gains time-scaled by ``s`` (``kp s^2``,
  ``kd s``). For a linear PD loop this executes the re-timed demonstration exactly as the 1x one, compressed in time:
  each sub-step requests what one original step requested, in ``1/s`` of the time, with dynamics ``s`` times faster.
  Gravity, contacts and the gripper are not time-scaled, and torques grow with ``s^2`` (the honest cost).
* ``action_range``: the admissible ``|a|`` per translation / rotation dimension, in unchanged units (1 = 5 cm /
  0.5 rad per policy step), so a re-timed 2x action that exceeds 1 is no longer clipped.
* ``kp`` / ``damping_ratio``: OSC gains (robosuite's default: 150, critically damped).
* ``absolute``: position-target OSC. The arm part of an action is the end-effector target itself (world-frame
  position in m, axis-angle orientation in rad), not an increment from wherever the hand happens to be, so a lag is
  not integrated into the path: the hand converges on the target the policy names. The ``track``, ``track2`` and
  ``track3`` presets add gains chosen for tracking, one per speed family: a target moving at ``s`` times the
  demonstrations' transit pace (6 mm per policy step at 1x) is followed about one 1x step behind along the path, so
  the time lag shrinks as ``1 / s`` (a PD loop's ``2 zeta / sqrt(kp)``: ``kp`` grows with ``s``, until the Panda's
  torque limits cap it near 3x), with a 5 cm step reached within 5 steps at under 5% overshoot. They need a policy
  that predicts absolute targets: a target farther than :data:`MAX_TARGET_DISTANCE` from the hand (a delta action
  read as a pose) is refused with a ``ValueError``, which ends a rollout's episode with that reason.

The honest cost: ``substeps`` multiplies the simulator and controller work per policy step (``sim_steps`` counts it)
and stiffer gains produce larger torques and jerk (:func:`jerk` measures it on a path).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from tempovla.common import did_you_mean
from tempovla.retime.rotations import matrix_to_quat, quat_to_matrix, quat_to_rotvec, rotvec_to_quat
from tempovla.sim import env as _env

#: LIBERO's no-op settle steps before the first policy step (:data:`tempovla.sim.env.SETTLE_STEPS`): part of the
#: execution protocol, named here for the layers that drive an env without building one (:mod:`tempovla.control`).
SETTLE_STEPS = _env.SETTLE_STEPS
POS_SCALE = _env.ACTION_POS_SCALE
ROT_SCALE = _env.ACTION_ROT_SCALE
BASE_FREQ = 20
SIM_STEPS_PER_BASE_STEP = 25  # robosuite: 0.002 s simulation step, 0.05 s control step
#: How far (m) an absolute target may lie from the hand: a path's next pose is centimetres away, a delta action read
#: as a world-frame position (the origin, give or take 5 cm) is most of a metre away.
MAX_TARGET_DISTANCE = 0.3


@dataclass(frozen=True)
class ControllerPreset:
    """Execution-side controller settings (see the module docstring).

    Args:
        name: preset name, reported in results.
        substeps: controller steps per policy step (each requests ``1/n`` of the action).
        speed_matched: at commanded speed ``s`` use ``round(s)`` sub-steps (at least ``substeps``) and time-scale the
            gains (``kp * s^2``, ``kd * s``), so a re-timed demonstration is executed as the 1x one, time-compressed.
        action_range: admissible ``|a|`` per translation / rotation dimension (units unchanged).
        kp: OSC stiffness at 1x.
        damping_ratio: OSC damping ratio (1 = critical).
        absolute: position-target OSC: the arm part of an action is the end-effector target (world-frame position,
            m, and axis-angle orientation, rad), held for every sub-step; ``action_range`` does not apply to it.
        speed_family: take the gains of the tracking preset of the commanded speed's family
            (:func:`tracking_preset`: ``track`` up to 1x, ``track2`` up to 2x, ``track3`` above), co-tuned with the
            speed as SAIL does; ``kp`` and ``damping_ratio`` are then the 1x family's.
        feedforward: velocity feed-forward for absolute targets: the target's own motion since the last policy step,
            times the PD loop's time constant ``kd / kp``, is added to the target sent (:func:`lead_target`). A PD
            loop follows a target moving at ``v`` ``v kd / kp`` behind; with the lead it follows on the path, so a
            policy that names the next pose and re-plans from where the hand is does not lose that lag per chunk.
        lookahead: take the feed-forward's motion from the policy's own chunk instead (needs ``feedforward``): the
            step from this target to the chunk's next one (:meth:`ControlledEnv.plan_targets`), so the lead
            anticipates a slow-down the chunk already names and a re-planned chunk's jump from the last one is never
            read as a velocity. Without a plan (or at a chunk's last row) it falls back to the step since the last
            target.
    """

    name: str
    substeps: int = 1
    speed_matched: bool = False
    action_range: float = 1.0
    kp: float = 150.0
    damping_ratio: float = 1.0
    absolute: bool = False
    speed_family: bool = False
    feedforward: bool = False
    lookahead: bool = False

    def __post_init__(self) -> None:
        if not 1 <= self.substeps <= SIM_STEPS_PER_BASE_STEP:
            raise ValueError(f"substeps must be in 1..{SIM_STEPS_PER_BASE_STEP}, got {self.substeps}")
        if not self.action_range >= 1.0:
            raise ValueError(f"action_range must be >= 1 (the default range), got {self.action_range}")
        if not self.kp > 0 or not self.damping_ratio > 0:
            raise ValueError(f"kp and damping_ratio must be > 0, got {self.kp}, {self.damping_ratio}")
        if self.speed_family and not self.absolute:
            raise ValueError(f"controller preset {self.name!r}: speed_family needs absolute targets")
        if self.feedforward and not self.absolute:
            raise ValueError(f"controller preset {self.name!r}: feedforward needs absolute targets")
        if self.lookahead and not self.feedforward:
            raise ValueError(f"controller preset {self.name!r}: lookahead needs feedforward")

    def at_speed(self, speed: float) -> tuple[int, float, float]:
        """(sub-steps, kp, kd) used at commanded ``speed``."""
        if self.speed_family:
            family = tracking_preset(speed)
            return self.substeps, family.kp, 2.0 * np.sqrt(family.kp) * family.damping_ratio
        s = float(speed) if self.speed_matched else 1.0
        n = max(self.substeps, min(SIM_STEPS_PER_BASE_STEP, round(s))) if self.speed_matched else self.substeps
        kp = self.kp * s**2
        return n, kp, 2.0 * np.sqrt(kp) * self.damping_ratio

    def to_dict(self) -> dict:
        return asdict(self)


CONTROLLER_PRESETS: dict[str, ControllerPreset] = {
    p.name: p
    for p in (
        ControllerPreset("default"),
        ControllerPreset("wide", action_range=4.0),
        ControllerPreset("stiff", kp=600.0, action_range=4.0),
        ControllerPreset("substep", substeps=4, action_range=4.0),
        ControllerPreset("matched", speed_matched=True, action_range=4.0),
        # position-target OSC, one per speed family: the stiffness that keeps the hand about one 1x step behind a
        # target moving at that family's pace, damped past critical where the arm's coupled x axis overshoots
        ControllerPreset("track", kp=1200.0, damping_ratio=1.3, absolute=True),
        ControllerPreset("track2", kp=2400.0, damping_ratio=1.3, absolute=True),
        ControllerPreset("track3", kp=3600.0, damping_ratio=1.4, absolute=True),
        # the three, each at its speed family (a scheduled speed switches the gains at the chunk boundary)
        ControllerPreset("track_matched", kp=1200.0, damping_ratio=1.3, absolute=True, speed_family=True),
        # the same with velocity feed-forward: no tracking lag on a steadily moving target
        ControllerPreset("track_ff", kp=1200.0, damping_ratio=1.3, absolute=True, speed_family=True, feedforward=True),
        # the same with the feed-forward read ahead along the policy's chunk
        ControllerPreset(
            "track_ahead",
            kp=1200.0,
            damping_ratio=1.3,
            absolute=True,
            speed_family=True,
            feedforward=True,
            lookahead=True,
        ),
    )
}
#: The tracking presets by the speed family they are tuned for.
TRACKING_PRESETS = {1.0: "track", 2.0: "track2", 3.0: "track3"}


def tracking_preset(speed: float) -> ControllerPreset:
    """The tracking preset of ``speed``'s family: the slowest family at least as fast (``track3`` above 3x)."""
    family = next((f for f in sorted(TRACKING_PRESETS) if speed <= f + 1e-9), max(TRACKING_PRESETS))
    return CONTROLLER_PRESETS[TRACKING_PRESETS[family]]


def controller_preset(name: str | ControllerPreset) -> ControllerPreset:
    if isinstance(name, ControllerPreset):
        return name
    if name not in CONTROLLER_PRESETS:
        hint = did_you_mean(name, CONTROLLER_PRESETS)
        raise ValueError(f"unknown controller preset {name!r}{hint}; presets: {', '.join(CONTROLLER_PRESETS)}")
    return CONTROLLER_PRESETS[name]


class ControlledEnv:
    """A :class:`~tempovla.sim.env.LiberoEnv` executed with a :class:`ControllerPreset`.

    Same interface as the wrapped env (``reset``, ``step``, ``check_success``, ``eef_pose``, ...); ``step`` takes one
    policy action and returns after the whole 0.05 s policy step, whatever the number of controller sub-steps.
    ``set_speed`` tells a speed-matched preset the commanded speed of the coming steps. The controller gap per
    *controller* step (the target sent in one control interval vs the motion realised in it, the paper's definition)
    is accumulated in ``control_gap`` (sums and count), beside the per-policy-step gap a rollout measures. Under an
    absolute preset (:attr:`action_mode` ``"absolute"``) the arm part of an action is the end-effector target, held
    for every sub-step, and the gap is the distance left to it (:func:`target_gap`).
    """

    def __init__(self, env: Any, preset: str | ControllerPreset = "default") -> None:
        self.env = env
        self.preset = controller_preset(preset)
        self.speed = 1.0
        self.sim_steps = 0
        self.policy_steps = 0
        self.control_gap = {"pos": 0.0, "rot": 0.0, "n": 0}
        self._last_target: np.ndarray | None = None
        self._plan: list[np.ndarray] = []
        self._plan_index = 0

    #: every controller sub-step renders (the cameras' sampling clock follows robosuite's own step)
    renders_on_request = False

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    @property
    def action_mode(self) -> str:
        """``"absolute"`` (the arm part of an action is the end-effector target) or ``"delta"`` (an increment)."""
        return "absolute" if self.preset.absolute else "delta"

    def action_limit(self) -> float:
        """The largest |a| per translation / rotation dimension a policy step admits at the current speed (no limit
        for absolute targets: they are poses, not increments)."""
        if self.preset.absolute:
            return math.inf
        return self.preset.at_speed(self.speed)[0] * self.preset.action_range

    def set_speed(self, speed: float) -> None:
        self.speed = float(speed)
        self._apply()

    def _apply(self) -> None:
        """Set gains and ranges on the controller (robosuite rebuilds it at every reset)."""
        p = self.preset
        _, kp, kd = p.at_speed(self.speed)
        ctrl = self.env.raw.robots[0].controller
        ctrl.kp = np.full(6, kp)
        ctrl.kd = np.full(6, kd)
        ctrl.use_delta = not p.absolute
        r = p.action_range
        ctrl.input_max, ctrl.input_min = np.full(6, r), np.full(6, -r)
        scale = np.array([POS_SCALE] * 3 + [ROT_SCALE] * 3)
        ctrl.output_max, ctrl.output_min = r * scale, -r * scale
        ctrl.action_scale = None  # robosuite recomputes the scaling from the ranges on the next action

    def reset(self, init_state: np.ndarray, *, settle_steps: int = 0) -> dict[str, np.ndarray]:
        # the settle steps run on LIBERO's own controller (robosuite rebuilds it at reset), as in LIBERO's protocol
        obs = self.env.reset(init_state, settle_steps=settle_steps)
        self.control_gap = {"pos": 0.0, "rot": 0.0, "n": 0}
        self._last_target = None
        self._plan, self._plan_index = [], 0
        self._apply()
        return obs

    def plan_targets(self, chunk: np.ndarray) -> None:
        """The policy's chunk about to be executed from its first row (absolute targets, the policy's layout):
        a ``lookahead`` preset leads each step's target along the step to the chunk's next row. Other presets
        ignore it."""
        if not self.preset.lookahead:
            return
        self._plan = [self._as_rotvec_target(np.asarray(a, dtype=np.float64)) for a in chunk]
        self._plan_index = 0

    @staticmethod
    def _as_rotvec_target(a: np.ndarray) -> np.ndarray:
        return np.concatenate([a[:3], target_rotvec(a), a[-1:]])  # robosuite's absolute OSC takes axis-angle

    def step(self, action: np.ndarray):
        p = self.preset
        a = np.asarray(action, dtype=np.float64).copy()
        n, _, _ = p.at_speed(self.speed)
        if not p.absolute:  # an increment is split over the sub-steps; an absolute target is held through them
            a[:6] = np.clip(a[:6], -n * p.action_range, n * p.action_range) / n
        else:
            a = self._as_rotvec_target(a)
            far = float(np.linalg.norm(a[:3] - self.env.eef_pose()[0]))
            if not far <= MAX_TARGET_DISTANCE:
                raise ValueError(
                    f"controller preset {p.name!r} takes absolute end-effector targets, got one {far:.2f} m from the "
                    f"hand (more than {MAX_TARGET_DISTANCE} m): a delta action? Run delta-action policies on a delta "
                    "preset (default, wide, stiff, substep, matched)"
                )
        sent = a
        if p.absolute and p.feedforward:
            _, kp, kd = p.at_speed(self.speed)
            lead_steps = (kd / kp) * BASE_FREQ
            i = self._plan_index
            if p.lookahead and i + 1 < len(self._plan) and np.allclose(self._plan[i], a):
                sent = lead_along(a, a, self._plan[i + 1], lead_steps)
            else:
                sent = lead_target(a, self._last_target, lead_steps)
            self._plan_index += 1
            self._last_target = a[:6].copy()
        raw = self.env.raw
        self.policy_steps += 1
        # Split the 25 simulation steps of a policy step as evenly as possible over the n controller steps.
        sims = np.diff(np.round(np.linspace(0, SIM_STEPS_PER_BASE_STEP, n + 1)).astype(int))
        out = None
        for k in sims:
            # robosuite runs int(control / model) simulation steps and advances its clock by control_timestep; the
            # nanosecond keeps the division from rounding down, without putting the clock measurably off.
            raw.control_timestep = k * raw.model_timestep + 1e-9
            pos0, rot0 = self.env.eef_pose()
            out = self.env.step(sent)
            pos1, rot1 = self.env.eef_pose()
            self._gap(a, pos0, rot0, pos1, rot1)
            self.sim_steps += int(k)
        raw.control_timestep = 1.0 / BASE_FREQ
        return out

    def _gap(self, a, pos0, rot0, pos1, rot1) -> None:
        if self.preset.absolute:
            g_pos, g_rot = target_gap(a, pos1, rot1)
        else:
            g_pos, g_rot = step_gap(a, pos0, rot0, pos1, rot1, action_range=self.preset.action_range)
        self.control_gap["pos"] += g_pos
        self.control_gap["rot"] += g_rot
        self.control_gap["n"] += 1


def make_controlled_env(
    suite: str, task: int, controller: str | ControllerPreset = "default", **env_kwargs: Any
) -> Any:
    """``make_env(suite, task, **env_kwargs)`` executed with a controller preset: the bare env for the default preset
    (nothing to change), a :class:`ControlledEnv` for any other. The one place an evaluation, a replay or a video
    builds the simulator it runs a preset on."""
    from tempovla.sim.env import make_env

    preset = controller_preset(controller)  # a bad name fails before a simulator is built
    env = make_env(suite, task, **env_kwargs)
    return env if preset.name == "default" else ControlledEnv(env, preset)


def step_gap(
    action: np.ndarray,
    pos0: np.ndarray,
    rot0: np.ndarray,
    pos1: np.ndarray,
    rot1: np.ndarray,
    *,
    action_range: float = 1.0,
) -> tuple[float, float]:
    """Controller gap of one control step (the paper's Table 6): |requested - realised| end-effector translation (m)
    and rotation (rad).

    The request is the action clipped to the admissible range and scaled by the controller's limits (5 cm / 0.5 rad
    per unit); rotations ``(3, 3)`` are compared in the world frame, where OSC_POSE applies the increment on the left
    (``R_goal = R_delta @ R``).
    """
    a = np.clip(np.asarray(action, dtype=np.float64)[:6], -action_range, action_range)
    pos_gap = float(np.linalg.norm(a[:3] * POS_SCALE - (np.asarray(pos1) - np.asarray(pos0))))
    realised = quat_to_rotvec(matrix_to_quat(np.asarray(rot1) @ np.asarray(rot0).T))
    rot_gap = float(np.linalg.norm(a[3:6] * ROT_SCALE - realised))
    return pos_gap, rot_gap


def target_rotvec(action: np.ndarray) -> np.ndarray:
    """The orientation of an absolute target as an axis-angle ``(3,)`` (world frame): the action's ``[3:6]`` when it
    is 7 wide (position, axis-angle, gripper), its normalised quaternion ``[3:7]`` (x, y, z, w) turned into one when
    it is 8 wide (the ``eef_absolute_quat`` layout, which a policy can learn: an axis-angle of a hand pointing down
    lies near pi, where its sign flips)."""
    a = np.asarray(action, dtype=np.float64)
    if len(a) == 7:
        return a[3:6]
    if len(a) == 8:
        q = a[3:7]
        norm = float(np.linalg.norm(q))
        if not norm > 1e-6:
            raise ValueError(f"an absolute target's quaternion must not be zero, got {q.tolist()}")
        return quat_to_rotvec(q / norm)
    raise ValueError(
        f"an absolute target is 7 wide (position, axis-angle, gripper) or 8 (position, quaternion x y z w, gripper), "
        f"got {len(a)}"
    )


#: The largest lead (m, rad) velocity feed-forward adds to a target: a re-planned chunk may start a few millimetres
#: off the last one, and that jump is not a velocity to extrapolate.
MAX_LEAD = (0.02, 0.2)


def lead_target(target: np.ndarray, last: np.ndarray | None, lead_steps: float) -> np.ndarray:
    """An absolute target ``(7,)`` (position, axis-angle, gripper) moved on along its own motion: ``lead_steps``
    times its change since ``last`` (the previous policy step's target, ``None`` at an episode's start: no lead), the
    position's lead at most ``MAX_LEAD[0]`` m and the rotation's at most ``MAX_LEAD[1]`` rad. The gripper is kept."""
    if last is None:
        return np.asarray(target, dtype=np.float64).copy()
    return lead_along(target, last, target, lead_steps)


def lead_along(target: np.ndarray, start: np.ndarray, end: np.ndarray, lead_steps: float) -> np.ndarray:
    """``target`` ``(7,)`` (position, axis-angle, gripper) moved by ``lead_steps`` times the motion from pose
    ``start`` to pose ``end`` (translation, and the rotation composed on the left: a world-frame turn), the lead at
    most ``MAX_LEAD`` (m, rad). The gripper is kept. :func:`lead_target` is the motion since the last target."""
    out = np.asarray(target, dtype=np.float64).copy()
    start, end = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    dpos = lead_steps * (end[:3] - start[:3])
    norm = float(np.linalg.norm(dpos))
    if norm > MAX_LEAD[0]:
        dpos *= MAX_LEAD[0] / norm
    rot_start, rot_end = quat_to_matrix(rotvec_to_quat(start[3:6])), quat_to_matrix(rotvec_to_quat(end[3:6]))
    rot = quat_to_matrix(rotvec_to_quat(out[3:6]))
    drot = lead_steps * quat_to_rotvec(matrix_to_quat(rot_end @ rot_start.T))
    angle = float(np.linalg.norm(drot))
    if angle > MAX_LEAD[1]:
        drot *= MAX_LEAD[1] / angle
    out[:3] += dpos
    out[3:6] = quat_to_rotvec(matrix_to_quat(quat_to_matrix(rotvec_to_quat(drot)) @ rot))
    return out


def target_gap(action: np.ndarray, pos1: np.ndarray, rot1: np.ndarray) -> tuple[float, float]:
    """Controller gap of one control step towards an absolute target: |target - reached| end-effector position (m)
    and the angle (rad) between the target orientation (:func:`target_rotvec`, world frame) and the reached rotation
    ``(3, 3)``."""
    a = np.asarray(action, dtype=np.float64)
    pos_gap = float(np.linalg.norm(a[:3] - np.asarray(pos1, dtype=np.float64)))
    target = quat_to_matrix(rotvec_to_quat(target_rotvec(a)))
    rot_gap = float(np.linalg.norm(quat_to_rotvec(matrix_to_quat(target @ np.asarray(rot1, dtype=np.float64).T))))
    return pos_gap, rot_gap


def jerk(path: np.ndarray, dt: float = 1.0 / BASE_FREQ) -> float:
    """Mean magnitude of the third finite difference of a ``(T, 3)`` end-effector path (m/s^3): how jerky it moved."""
    x = np.asarray(path, dtype=np.float64)
    if len(x) < 4:
        return 0.0
    return float(np.linalg.norm(np.diff(x, n=3, axis=0), axis=1).mean() / dt**3)
