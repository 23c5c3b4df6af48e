"""The motion primitives every skill is built from, closed-loop on the live end-effector pose and paced like a
human (see :mod:`tempovla.expert.pace`): move, line up, hold, watch the fingers, and the basic pick and place.

The OSC controller realizes only part of each request, so every movement closes the loop on the pose it reads,
and the expert keeps working under the pace's noise, overshoots and pauses. A failed grasp (object not lifted) is
retried once, like a human operator would.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tempovla.expert.geometry import (
    EMPTY_GRIP,
    FINGERTIP_DROP,
    GRIP_CLOSE,
    GRIP_OPEN,
    LINE_UP_TOL,
    NECK_WIDTH,
    OPEN_GAP,
    PALM_ABOVE_GRASP,
    R_DOWN,
    TALL,
    WEAK_GRIP,
    rot_z,
    rotvec_of,
    yaw_for_axis,
)
from tempovla.expert.pace import HUMAN_PACE, EpisodePace, PaceConfig
from tempovla.expert.scene import Scene
from tempovla.sim.env import LiberoEnv

#: Recording ends once the goal has held this many steps past its first successful step, the expert carrying on with
#: its skill meanwhile: the rule of robosuite's and LIBERO's demonstration collection scripts, which stop a human demo
#: only after 10 more steps of success (``collect_human_demonstrations.py``, ``task_completion_hold_count``). Stopping
#: at the first successful step instead ended a demo at the instant the goal became true, often with the object
#: still held and only just touching its container (LIBERO's ``in`` is contact plus containment): a re-timed copy
#: that lowered it a few millimetres less never made the contact (libero_10, traced).
SUCCESS_HOLD = 10
#: How far (m, sideways) an object may move during the settle steps, before the expert's first action, before the
#: placement counts as having thrown it: LIBERO's sampler sometimes puts an object into its neighbour (libero_spatial
#: task 8's bowl into the plate, seed 31: 5 of 50 placements threw the bowl 0.6-1.3 m, off the table).
THROWN = 0.10
#: The failure reason of an attempt whose placement threw an object before the first action.
THROWN_REASON = "placement threw an object"


@dataclass
class Recorder:
    """Collects what an episode needs to be written: actions, observations and MuJoCo states before each action."""

    actions: list[np.ndarray] = field(default_factory=list)
    obs: list[dict[str, np.ndarray]] = field(default_factory=list)
    states: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)


class OutOfSteps(Exception):
    """The episode's step budget is spent."""


class TaskDone(Exception):
    """The goal has held :data:`SUCCESS_HOLD` steps past its first success: recording stops, as LIBERO's human
    demonstrations were stopped."""


class Expert:
    """The human-paced motions on a :class:`LiberoEnv` (move, hold, pause) and the pick and place that
    :class:`~tempovla.expert.skills.SkillExpert` composes into a task's skills, recording the demonstration.

    Args:
        env: the environment, already reset to the episode's initial state.
        rng: the episode's random generator (pace, noise and discrete decisions).
        pace: pacing distribution.
        max_steps: hard cap on the episode length.
        success_hold: recording ends once the goal has held this many steps past its first success.
    """

    def __init__(
        self,
        env: LiberoEnv,
        rng: np.random.Generator,
        pace: PaceConfig = HUMAN_PACE,
        max_steps: int = 600,
        success_hold: int = SUCCESS_HOLD,
    ) -> None:
        self.env, self.rng, self.max_steps, self.success_hold = env, rng, max_steps, success_hold
        self.pace: EpisodePace = pace.sample(rng)
        self.scene = Scene(env)
        self.rec = Recorder()
        self.gripper = GRIP_OPEN
        self.obs: dict[str, np.ndarray] | None = None
        self.yaw = 0.0
        #: the held object is pinched thin (:data:`WEAK_GRIP`): it is carried without pauses, like a person hurries
        #: with something slipping out of the hand
        self.weak_grip = False
        #: consecutive steps (the last one included) at which the goal has held
        self.success_run = 0

    # ------------------------------------------------------------------------------------------------ low level
    def _act(self, action: np.ndarray) -> None:
        if len(self.rec.actions) >= self.max_steps:
            raise OutOfSteps
        action = np.clip(action, -1.0, 1.0)
        self.rec.states.append(self.env.get_sim_state())
        self.rec.obs.append(self.obs)  # type: ignore[arg-type]
        self.obs, reward, _, _ = self.env.step(action)
        self.rec.actions.append(action)
        self.rec.rewards.append(reward)
        self.success_run = self.success_run + 1 if self.env.check_success() else 0
        if self.success_run > self.success_hold:
            raise TaskDone

    def commanded_orientation(self, target_r: np.ndarray) -> np.ndarray:
        """The orientation the rotation commands turn to when asked for ``target_r``: itself here (the skills' expert
        holds a lean or a horizontal grasp instead)."""
        return target_r

    def _rot_cmd(self, target_r: np.ndarray) -> np.ndarray:
        _, r = self.env.eef_pose()
        return self.pace.rotation(rotvec_of(self.commanded_orientation(target_r) @ r.T))

    def move(
        self,
        target: np.ndarray | Callable[[], np.ndarray],
        *,
        tol: float = 0.01,
        scale: float = 1.0,
        max_steps: int = 120,
        overshoot: bool = False,
        precise: bool = False,
    ) -> None:
        """Move the gripper to ``target`` (a point or a callable returning one), keeping the current yaw target."""
        get = target if callable(target) else (lambda: np.asarray(target, dtype=np.float64))
        extra = self.pace.overshoot() if overshoot else 0.0
        hesitant = self.pace.hesitant()
        start, _ = self.env.eef_pose()
        aim_over = None
        if extra > 0:
            d = get() - start
            n = np.linalg.norm(d)
            if n > 0.08:  # only long free-space moves overshoot; short precise ones do not
                aim_over = get() + d / n * extra
        target_r = rot_z(self.yaw) @ R_DOWN
        best, since_best = np.inf, 0
        for k in range(max_steps):
            pos, _ = self.env.eef_pose()
            goal = aim_over if aim_over is not None else get()
            err = goal - pos
            dist = float(np.linalg.norm(err))
            # blocked by contact (a wall, the table): a person stops pushing after a moment
            if dist < best - 0.002:
                best, since_best = dist, 0
            else:
                since_best += 1
                if since_best > 12 and aim_over is None:
                    break
            if aim_over is not None and dist < 0.012:
                aim_over = None  # overshoot reached: now correct back to the real target
                continue
            if aim_over is None and dist < tol:
                break
            mag = self.pace.speed(k, dist, scale=scale * (0.6 if precise else 1.0), hesitant=hesitant and k < 15)
            direction = err / max(dist, 1e-9)
            noise = self.pace.trans_noise(mag) * (0.4 if precise else 1.0)
            rot = self._rot_cmd(target_r) + self.pace.rot_noise(mag)
            # per-axis cap: a re-timed (faster) copy of this step must still fit the controller's range
            self._act(np.concatenate([self.pace.cap(direction * mag + noise), rot, [self.gripper]]))

    def line_up(self, target: Callable[[], np.ndarray], *, tol: float = LINE_UP_TOL, max_steps: int = 100) -> None:
        """Stay at ``target`` while the hand turns to the current yaw target, until its orientation error is under
        ``tol``: a move ends on its position alone, and a hand that still has a large turn to make comes down with
        its fingers across the object (or one finger lower than the other)."""
        target_r = rot_z(self.yaw) @ R_DOWN
        # checked against what the commands turn to: under a lean, the untilted target is never reached and the hand
        # held still for all of max_steps
        want = self.commanded_orientation(target_r)
        for k in range(max_steps):
            pos, r = self.env.eef_pose()
            if float(np.linalg.norm(rotvec_of(want @ r.T))) < tol:
                break
            err = target() - pos
            dist = float(np.linalg.norm(err))
            mag = self.pace.speed(k, dist, scale=0.6)
            step = self.pace.cap(err / max(dist, 1e-9) * mag)
            self._act(np.concatenate([step, self._rot_cmd(target_r), [self.gripper]]))

    def hold(self, steps: int, *, gripper: float | None = None) -> None:
        """Stay (almost) still for ``steps`` steps, optionally switching the gripper."""
        if gripper is not None:
            self.gripper = gripper
        for _ in range(steps):
            # a resting hand on a teleop device drifts below the idle threshold, it is not exactly zero
            jitter = self.rng.normal(0.0, 0.004, 3)
            rot = self.rng.normal(0.0, 0.002, 3)
            self._act(np.concatenate([jitter, rot, [self.gripper]]))

    def watch_fingers(self, max_steps: int = 30) -> None:
        """Stay still while the fingers are still moving (a person watches them close or open), at least 4 steps."""
        last = self.scene.gripper_width()
        for k in range(max_steps):
            self.hold(1)
            w = self.scene.gripper_width()
            if k >= 3 and abs(w - last) < 5e-4:
                break
            last = w

    def watch_hand(self, max_steps: int = 20) -> None:
        """Stay still until the hand has stopped (the controller is still carrying it when a move ends), then react.

        The still time is the arm's braking time plus a reaction time at least as long: a copy re-timed to 2x
        reaches the gripper switch after half the still time, and the arm brakes in the same wall time at any speed,
        so the fingers still close (or open) where the 1x demo had them."""
        last, _ = self.env.eef_pose()
        for k in range(max_steps):
            self.hold(1)
            pos, _ = self.env.eef_pose()
            if k >= 1 and np.linalg.norm(pos - last) < 5e-4:
                break
            last = pos
        self.hold(self.pace.dwell("settle"))

    def pause(self) -> None:
        n = self.pace.pause_length()
        if n:
            self.hold(n)

    # ----------------------------------------------------------------------------------------------- geometry
    def grasp_plan(self, obj: str) -> tuple[np.ndarray, float, float]:
        """Grasp point (world), gripper yaw and approach height above it, from the object's geometry."""
        lo, hi = self.scene.box(obj)
        center = (lo + hi) / 2.0
        half, axes = self.scene.local_extent(obj)
        height = hi[2] - lo[2]
        name = obj.lower()
        if "bowl" in name or "ramekin" in name or "plate" in name:
            # bowls: grip the rim on the side nearest the robot's default hand position, fingers across the wall
            radius = float(min(half.max(), (hi[0] - lo[0]) / 2.0))
            rim_dir = np.array([-1.0, 0.0])  # toward the robot base (world -x)
            pt = np.array([center[0] + rim_dir[0] * (radius - 0.018), center[1], hi[2] - 0.025])
            yaw = yaw_for_axis(rim_dir)
            return pt, yaw, 0.08
        # boxes and bottles: close across the short horizontal side
        short_axis = axes[:, int(np.argmin(half))]
        short_axis = short_axis[:2] / max(np.linalg.norm(short_axis[:2]), 1e-9)
        yaw = yaw_for_axis(short_axis) if abs(half[0] - half[1]) > 0.004 else 0.0
        if height > TALL:
            # tall bottles: grip near the top, where the neck is graspable and tipping is unlikely; a thin neck with
            # its top clear of the palm (pressed into it, the wine bottle's neck tipped and pushed the hand aside
            # before the close), anything wide up there (a carton, a moka pot) 4.5 cm under the top, as before
            neck = self.scene.top_width(obj, PALM_ABOVE_GRASP + 0.005) < NECK_WIDTH
            knob = self.scene.knob(obj) if 2.0 * float(half.min()) > OPEN_GAP else None
            if knob is not None and not neck:
                # too wide for the open fingers about its body (a moka pot: one finger came down on its corner, 4-7
                # cm over the grasp, and pushed it aside): by the knob on its top, the fingertips just over the rest
                # of the top. Everything else of the pot stands lower, so nothing meets the fingers on the way down.
                xy, rest_top = knob
                return np.array([xy[0], xy[1], rest_top + FINGERTIP_DROP + 0.002]), yaw, 0.08
            z = hi[2] - (PALM_ABOVE_GRASP + 0.005 if neck else 0.045)
        else:
            z = max(center[2], lo[2] + 0.012, hi[2] - 0.03)
        return np.array([center[0], center[1], z]), yaw, 0.08

    def place_point(self, target: str, obj: str) -> tuple[np.ndarray, float, float, float]:
        """Release point of the gripper for the held ``obj`` over ``target`` (an object body or a region site).

        Returns:
            The gripper's release point, the height of the surface the object goes onto, the lowest height the
            gripper may take (the hand must stay above a container's walls) and the height to carry the object at.
        """
        sites = self.env.raw.object_sites_dict
        olo, ohi = self.scene.box(obj)
        pos, _ = self.env.eef_pose()
        hang = max(pos[2] - olo[2], 0.0)  # the object hangs below the gripper by (grip point - object bottom)
        # aim the object's centre, not the gripper's, at the target: grasps are rarely perfectly centred
        offset = pos[:2] - (olo[:2] + ohi[:2]) / 2.0
        # a swinging or tilted object makes the box centre a poor guide: trust it for a couple of centimetres only
        n = float(np.linalg.norm(offset))
        if n > 0.02:
            offset *= 0.02 / n
        clearance = -np.inf
        top = -np.inf
        if target in sites:
            site = sites[target]
            p = self.scene.site_pos(target)
            size = np.asarray(getattr(site, "size", [0.0, 0.0, 0.0]), dtype=np.float64)
            parent = getattr(site, "parent_name", None)
            if target.endswith("contain_region") and parent:
                # into a container: the bottom of the region, but the hand must stay above the walls
                surface = p[2] - size[2] + 0.01 if len(size) > 2 else p[2]
                top = self.scene.box(parent)[1][2]
                clearance = top - 0.045 + 0.025
            else:
                surface = p[2]
            xy = p[:2]
        else:
            lo, hi = self.scene.box(target)
            surface, xy = hi[2], (lo[:2] + hi[:2]) / 2.0
        z = max(surface + hang + 0.015, clearance)
        # carry high enough that the hanging object clears the target's rim (a basket wall, a plate's edge)
        carry = max(z + 0.06, max(top, surface) + hang + 0.035)
        return np.array([xy[0] + offset[0], xy[1] + offset[1], z]), float(surface), float(clearance), float(carry)

    def _support_half_width(self, target: str) -> float:
        """The smaller horizontal half extent (m) of a region site ``target`` (a wine rack's cradle: 1.2 cm), inf for
        an object (a plate, a bowl) or a site without a size."""
        sites = self.env.raw.object_sites_dict
        if target not in sites or not hasattr(sites[target], "size"):
            return float("inf")
        half = np.abs(np.asarray(self.env.sim.data.get_site_xmat(target)) @ np.asarray(sites[target].size))
        return float(np.min(half[:2]))

    # ------------------------------------------------------------------------------------------------- skills
    def pick(self, obj: str) -> bool:
        """Grasp and lift ``obj``; True when it came up with the gripper."""
        _, yaw, _ = self.grasp_plan(obj)
        self.yaw = yaw

        # line up precisely above the object before going down: the open fingers clear a can by under a centimetre.
        # The target is re-read every step: objects settle during the first steps of an episode.
        def hover() -> np.ndarray:
            # high enough that the fingertips pass over the object's top: a tall bottle is knocked over otherwise
            p = self.grasp_plan(obj)[0]
            return np.array([p[0], p[1], max(p[2] + 0.05, self.scene.box(obj)[1][2] + 0.04)])

        via = self.approach_height(obj, hover())
        if via is not None:
            # something tall stands beside the object on the way down: come in above it, then go straight down
            self.move(lambda: np.array([*hover()[:2], via]), tol=0.01, overshoot=True)
        self.move(hover, tol=0.005, overshoot=via is None)
        if self.stopped_over(obj, hover()):
            return False
        self.line_up(hover)
        self.pause()
        pt, yaw, _ = self.grasp_plan(obj)
        self.yaw = yaw
        self.move(pt, tol=0.006, precise=True, max_steps=60)
        self.watch_hand()
        z0 = self.scene.box(obj)[0][2]
        # close, watch the fingers until they stop, then react: the still time is the fingers' time plus a reaction
        # time at least as long, so a copy re-timed to 2x (half the still time) still lifts a closed grasp
        self.gripper = GRIP_CLOSE
        self.watch_fingers()
        self.hold(self.pace.dwell("grasp"))
        self.weak_grip = self.scene.gripper_width() < WEAK_GRIP
        slide = self.lift_clearance(obj, pt)
        if slide.any():
            # drag it out from under what stands over it, a centimetre off the table, then lift
            pt = pt + slide
            self.move(pt + np.array([0.0, 0.0, 0.01]), tol=0.01, precise=True, max_steps=60)
        self.move(pt + np.array([0.0, 0.0, 0.15]), tol=0.015, scale=0.8, max_steps=60)
        # came up with the hand, and the fingers did not close on nothing (about 0.001 apart): a bowl's rim pinched
        # between them reads 0.004 (at a 0.004 threshold the rim grasp was let go and tried again)
        lifted = self.scene.box(obj)[0][2] > z0 + 0.04 and self.scene.gripper_width() > EMPTY_GRIP
        return bool(lifted)

    def approach_height(self, obj: str, hover: np.ndarray) -> float | None:
        """Height to come in at above ``hover`` before going down to grasp ``obj``, or None for the straight move:
        None here (the skills' expert checks the neighbours on the way,
        :func:`tempovla.expert.geometry.approach_height`)."""
        return None

    def stopped_over(self, obj: str, hover: np.ndarray) -> bool:
        """Whether the pick of ``obj`` gives up at once, the hand having stopped above its ``hover`` point: never
        here (the skills' expert gives up on an open drawer's front: ``SkillExpert.stopped_over``)."""
        return False

    def lift_clearance(self, obj: str, pt: np.ndarray) -> np.ndarray:
        """World shift (3,) to slide ``obj``, gripped at ``pt``, before lifting it: none here (the scenes of
        libero_object and libero_spatial have nothing standing over an object; the skills' expert has drawers)."""
        return np.zeros(3)

    def place(self, obj: str, target: str) -> None:
        """Carry the held ``obj`` above ``target``, lower it and release."""
        release, surface, clearance, carry = self.place_point(target, obj)
        pos, _ = self.env.eef_pose()
        carry_z = max(carry, pos[2])
        # a tall object held by its neck swings about the finger axis when the hand accelerates hard: carry it gently
        lo, hi = self.scene.box(obj)
        gentle = 0.6 if hi[2] - lo[2] > TALL else 1.0
        self.move(
            lambda: np.array([release[0], release[1], carry_z]),
            tol=0.012,
            overshoot=gentle == 1.0,
            scale=gentle,
            max_steps=200,
        )
        if not self.weak_grip:
            self.pause()

        # a tall bottle let go above a support narrower than itself tips over (off a wine rack's 2.4-cm cradle, traced
        # on libero_goal task 9): it goes down until it nearly touches; anything else (a moka pot onto the stove
        # went over when set down that low, libero_10 task 8) is let go a little higher
        narrow = self._support_half_width(target) < float(np.min(hi[:2] - lo[:2])) / 2.0
        onto_cradle = hi[2] - lo[2] > TALL and narrow
        gap = 0.003 if onto_cradle else 0.012

        def lower() -> np.ndarray:
            # lower until the object's own bottom is just above the surface: pressing a held object into a thin
            # container bottom can push it through, and a slipped grasp makes the gripper height a poor guide
            p, _ = self.env.eef_pose()
            bottom = self.scene.box(obj)[0][2]
            # onto a cradle narrower than the object, aim it as it hangs now: a bottle held by its neck shifts in
            # the fingers during the carry (traced on libero_goal task 9, seed 31, attempt 1: 1.8 cm off the
            # 2.4-cm cradle at the release, and it fell), so the offset read at the start no longer holds
            xy = self.place_point(target, obj)[0][:2] if onto_cradle else release[:2]
            return np.array([xy[0], xy[1], max(p[2] + surface + gap - bottom, clearance)])

        self.move(lower, tol=0.008, precise=True, max_steps=60)
        self.watch_hand()
        # do not pull away before the fingers have let go (a tall bottle held by its neck gets dragged out otherwise),
        # and then only after a reaction time: the same headroom for re-timing as at the grasp
        self.gripper = GRIP_OPEN
        self.weak_grip = False
        self.watch_fingers()
        self.hold(self.pace.dwell("release"))
        pos, _ = self.env.eef_pose()
        self.move(pos + np.array([0.0, 0.0, 0.08]), tol=0.015, max_steps=40)
