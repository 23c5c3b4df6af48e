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
    GRIP,
    GRIP_CLOSE,
    GRIP_OPEN,
    HAND,
    R_DOWN,
    SHAPE,
    UPRIGHT,
    Grasp,
    rot_z,
    rotvec_of,
    yaw_for_axis,
)
from tempovla.expert.pace import HUMAN_PACE, EpisodePace, PaceConfig
from tempovla.expert.scene import Scene
from tempovla.sim.env import LiberoEnv

#: Recording ends once the goal has held this many steps past its first successful step, the expert carrying on with
#: its skill meanwhile: the rule of robosuite's and LIBERO's demonstration collection scripts, which stop a human demo
#: only after 10 more steps of success (``collect_human_demonstrations.py``, ``task_completion_hold_count``). A demo
#: then does not end at the instant the goal becomes true, the object still held and only just touching its container
#: (LIBERO's ``in`` is contact plus containment), where a re-timed copy may never make the contact.
SUCCESS_HOLD = 10
#: How far (m, sideways) an object may move during the settle steps, before the expert's first action, before the
#: placement counts as having thrown it: LIBERO's sampler sometimes puts an object into its neighbour, which throws
#: it (a bowl put into a plate flies off the table).
THROWN = 0.10
#: The failure reason of an attempt whose placement threw an object before the first action.
THROWN_REASON = "placement threw an object"
#: The slot of an object that has its target to itself: ``(k, n)``, the k-th of n objects sharing one target.
ALONE = (0, 1)


@dataclass(frozen=True)
class MotionTuning:
    """How the closed-loop motions move, turn, wait and stop (m, steps, action scales)."""

    tol: float = 0.01  # a move ends this near its target
    max_steps: int = 120  # a move's step budget
    overshoot_from: float = 0.08  # only a free-space move longer than this overshoots; short precise ones do not
    progress: float = 0.002  # a step that comes nearer by less than this makes no progress (blocked by contact)
    stall_steps: int = 12  # after this many steps without progress a move stops pushing, as a person does
    overshoot_reached: float = 0.012  # the overshoot point counts as reached this near: correct back to the target
    precise_speed: float = 0.6  # speed scale of a precise move (down to a grasp, a release)
    precise_noise: float = 0.4  # command-noise scale of a precise move
    hesitant_steps: int = 15  # a hesitant move creeps for its first this many steps
    line_up_tol: float = 0.2  # rad: a hand still turning by more at the hover point waits there before going down
    line_up_steps: int = 100  # the most steps a line-up waits for the turn
    line_up_speed: float = 0.6  # speed scale of the line-up's hold on its point
    hold_drift: float = 0.004  # std of a resting hand's translation command: a teleop device drifts, not zero
    hold_turn: float = 0.002  # std of its rotation command
    fingers_steps: int = 30  # the most steps spent watching the fingers
    fingers_first_still: int = 3  # the first step (from 0) the fingers may count as stopped: 4 watched at least
    hand_steps: int = 20  # the most steps spent waiting for the hand to stop
    hand_first_still: int = 1  # the first step (from 0) at which the hand may count as stopped
    still: float = 5e-4  # fingers (their opening) or hand moving less than this in a step have stopped


#: How the primitives move.
MOTION = MotionTuning()


@dataclass(frozen=True)
class PickTuning:
    """Where the base pick grips an object, and how it comes down, closes and lifts (m, steps, action scales)."""

    approach: float = 0.08  # the approach height over the grasp point the grasp plan gives
    rim_inset: float = 0.018  # a bowl's grasp point inside its rim, fingers across the wall
    rim_drop: float = 0.025  # a bowl's grasp point under its top
    square: float = 0.004  # half extents closer than this: a round or square footprint, gripped at yaw 0
    palm_margin: float = 0.005  # a bottle's neck top clears the palm by this
    wide_top_drop: float = 0.045  # anything wide at its top (a carton) is gripped this far under the top
    over_rest: float = 0.002  # a knob-held object: the fingertips stay this far over the rest of its top
    short_over_bottom: float = 0.012  # a short object is gripped at least this far over its bottom
    short_under_top: float = 0.03  # and at least this far under its top
    hover_over_grasp: float = 0.05  # the hover point over the grasp point
    hover_over_top: float = 0.04  # and over the object's top: the fingertips pass over it on the way in
    via_tol: float = 0.01  # tolerance of the move to above a tall neighbour
    hover_tol: float = 0.005  # tolerance of the move to the hover point (the open fingers clear a can by under 1 cm)
    down_tol: float = 0.006  # tolerance of the move down to the grasp point
    down_steps: int = 60  # its step budget
    drag_height: float = 0.01  # an object slid out from under a fixture is dragged this far off the table
    drag_tol: float = 0.01  # tolerance of that slide
    drag_steps: int = 60  # its step budget
    lift: float = 0.15  # how high the hand lifts a grasped object
    lift_tol: float = 0.015  # tolerance of the lift
    lift_speed: float = 0.8  # speed scale of the lift
    lift_steps: int = 60  # its step budget
    lifted: float = 0.04  # an object whose bottom rose more than this came up with the hand


#: How the base pick grasps.
PICK = PickTuning()


@dataclass(frozen=True)
class PlaceTuning:
    """Where the base place releases an object, and how it carries, lowers and lets go (m, steps, action scales)."""

    offset_trust: float = 0.02  # the held object's offset from the hand is trusted up to this (a swinging box misleads)
    region_floor: float = 0.01  # a container region's floor over the region site's lower face
    under_wall_top: float = 0.045  # how far under a container's wall top the hand's lowest point may go...
    over_wall_top: float = 0.025  # ...raised by this: the hand stays above the walls
    over_surface: float = 0.015  # the release point holds the object's bottom this far over the surface
    carry_over_release: float = 0.06  # the carry height over the release point
    carry_over_rim: float = 0.035  # the hanging object clears the target's rim (a basket wall, a plate's edge) by this
    carry_tol: float = 0.012  # tolerance of the carry to above the target
    carry_steps: int = 200  # its step budget
    gentle_speed: float = 0.6  # speed scale of a tall object's carry (held by its neck, it swings when jerked)
    cradle_gap: float = 0.003  # a tall object onto a support narrower than itself goes down until it nearly touches
    release_gap: float = 0.012  # anything else is let go this far over the surface
    lower_tol: float = 0.008  # tolerance of the lowering
    lower_steps: int = 60  # its step budget
    rise: float = 0.08  # how far the hand rises after the release
    rise_tol: float = 0.015  # tolerance of that rise
    rise_steps: int = 40  # its step budget


#: How the base place releases.
PLACE = PlaceTuning()


@dataclass(frozen=True)
class PickResult:
    """How a pick ended: ``lifted`` when the object came up with the gripper; ``stopped_over`` when it gave up at
    once, the hand stopped above its hover point (:meth:`Expert.stopped_over`). True when lifted."""

    lifted: bool
    stopped_over: bool = False

    def __bool__(self) -> bool:
        return self.lifted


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
        #: the held object is pinched thin (``GRIP.weak``): it is carried without pauses, like a person hurries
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

    def _rot_cmd(self, target_r: np.ndarray, grasp: Grasp = UPRIGHT) -> np.ndarray:
        """The rotation command toward what ``grasp`` turns ``target_r`` into (:meth:`Grasp.orientation`)."""
        _, r = self.env.eef_pose()
        return self.pace.rotation(rotvec_of(grasp.orientation(target_r) @ r.T))

    def move(
        self,
        target: np.ndarray | Callable[[], np.ndarray],
        *,
        tol: float = MOTION.tol,
        scale: float = 1.0,
        max_steps: int = MOTION.max_steps,
        overshoot: bool = False,
        precise: bool = False,
        grasp: Grasp = UPRIGHT,
    ) -> None:
        """Move the gripper to ``target`` (a point or a callable returning one), keeping the current yaw target, the
        hand held as ``grasp`` turns it."""
        get = target if callable(target) else (lambda: np.asarray(target, dtype=np.float64))
        extra = self.pace.overshoot() if overshoot else 0.0
        hesitant = self.pace.hesitant()
        start, _ = self.env.eef_pose()
        aim_over = None
        if extra > 0:
            d = get() - start
            n = np.linalg.norm(d)
            if n > MOTION.overshoot_from:
                aim_over = get() + d / n * extra
        target_r = rot_z(self.yaw) @ R_DOWN
        best, since_best = np.inf, 0
        for k in range(max_steps):
            pos, _ = self.env.eef_pose()
            goal = aim_over if aim_over is not None else get()
            err = goal - pos
            dist = float(np.linalg.norm(err))
            # blocked by contact (a wall, the table): a person stops pushing after a moment
            if dist < best - MOTION.progress:
                best, since_best = dist, 0
            else:
                since_best += 1
                if since_best > MOTION.stall_steps and aim_over is None:
                    break
            if aim_over is not None and dist < MOTION.overshoot_reached:
                aim_over = None  # overshoot reached: now correct back to the real target
                continue
            if aim_over is None and dist < tol:
                break
            speed = scale * (MOTION.precise_speed if precise else 1.0)
            mag = self.pace.speed(k, dist, scale=speed, hesitant=hesitant and k < MOTION.hesitant_steps)
            direction = err / max(dist, 1e-9)
            noise = self.pace.trans_noise(mag) * (MOTION.precise_noise if precise else 1.0)
            rot = self._rot_cmd(target_r, grasp) + self.pace.rot_noise(mag)
            # per-axis cap: a re-timed (faster) copy of this step must still fit the controller's range
            self._act(np.concatenate([self.pace.cap(direction * mag + noise), rot, [self.gripper]]))

    def line_up(
        self,
        target: Callable[[], np.ndarray],
        *,
        tol: float = MOTION.line_up_tol,
        max_steps: int = MOTION.line_up_steps,
        grasp: Grasp = UPRIGHT,
    ) -> None:
        """Stay at ``target`` while the hand turns to the current yaw target (as ``grasp`` holds it), until its
        orientation error is under ``tol``: a move ends on its position alone, and a hand that still has a large turn
        to make comes down with its fingers across the object (or one finger lower than the other)."""
        target_r = rot_z(self.yaw) @ R_DOWN
        # checked against what the commands turn to: under a lean the untilted target is never reached
        want = grasp.orientation(target_r)
        for k in range(max_steps):
            pos, r = self.env.eef_pose()
            if float(np.linalg.norm(rotvec_of(want @ r.T))) < tol:
                break
            err = target() - pos
            dist = float(np.linalg.norm(err))
            mag = self.pace.speed(k, dist, scale=MOTION.line_up_speed)
            step = self.pace.cap(err / max(dist, 1e-9) * mag)
            self._act(np.concatenate([step, self._rot_cmd(target_r, grasp), [self.gripper]]))

    def hold(self, steps: int, *, gripper: float | None = None) -> None:
        """Stay (almost) still for ``steps`` steps, optionally switching the gripper."""
        if gripper is not None:
            self.gripper = gripper
        for _ in range(steps):
            # a resting hand on a teleop device drifts below the idle threshold, it is not exactly zero
            jitter = self.rng.normal(0.0, MOTION.hold_drift, 3)
            rot = self.rng.normal(0.0, MOTION.hold_turn, 3)
            self._act(np.concatenate([jitter, rot, [self.gripper]]))

    def watch_fingers(self, max_steps: int = MOTION.fingers_steps) -> None:
        """Stay still while the fingers are still moving (a person watches them close or open), at least 4 steps."""
        last = self.scene.gripper_width()
        for k in range(max_steps):
            self.hold(1)
            w = self.scene.gripper_width()
            if k >= MOTION.fingers_first_still and abs(w - last) < MOTION.still:
                break
            last = w

    def watch_hand(self, max_steps: int = MOTION.hand_steps) -> None:
        """Stay still until the hand has stopped (the controller is still carrying it when a move ends), then react.

        The still time is the arm's braking time plus a reaction time at least as long: a copy re-timed to 2x
        reaches the gripper switch after half the still time, and the arm brakes in the same wall time at any speed,
        so the fingers still close (or open) where the 1x demo had them."""
        last, _ = self.env.eef_pose()
        for k in range(max_steps):
            self.hold(1)
            pos, _ = self.env.eef_pose()
            if k >= MOTION.hand_first_still and np.linalg.norm(pos - last) < MOTION.still:
                break
            last = pos
        self.hold(self.pace.dwell("settle"))

    def pause(self) -> None:
        n = self.pace.pause_length()
        if n:
            self.hold(n)

    # ----------------------------------------------------------------------------------------------- geometry
    def grasp_plan(self, obj: str, grasp: Grasp = UPRIGHT) -> tuple[np.ndarray, float, float]:
        """Grasp point (world), gripper yaw and approach height above it, from the object's geometry. A rim is
        gripped toward the robot here, whatever ``grasp.rim_side`` (the skills' expert grips the side it asks for)."""
        lo, hi = self.scene.box(obj)
        center = (lo + hi) / 2.0
        half, axes = self.scene.local_extent(obj)
        height = hi[2] - lo[2]
        name = obj.lower()
        if "bowl" in name or "ramekin" in name or "plate" in name:
            # bowls: grip the rim on the side nearest the robot's default hand position, fingers across the wall
            radius = float(min(half.max(), (hi[0] - lo[0]) / 2.0))
            rim_dir = np.array([-1.0, 0.0])  # toward the robot base (world -x)
            pt = np.array([center[0] + rim_dir[0] * (radius - PICK.rim_inset), center[1], hi[2] - PICK.rim_drop])
            yaw = yaw_for_axis(rim_dir)
            return pt, yaw, PICK.approach
        # boxes and bottles: close across the short horizontal side
        short_axis = axes[:, int(np.argmin(half))]
        short_axis = short_axis[:2] / max(np.linalg.norm(short_axis[:2]), 1e-9)
        yaw = yaw_for_axis(short_axis) if abs(half[0] - half[1]) > PICK.square else 0.0
        if height > SHAPE.tall:
            # tall bottles: grip near the top, where the neck is graspable and tipping is unlikely; a thin neck with
            # its top clear of the palm (pressed into it, a neck tips and pushes the hand aside before the close),
            # anything wide up there (a carton, a moka pot) a little further under the top
            neck = self.scene.top_width(obj, HAND.palm + PICK.palm_margin) < SHAPE.neck_width
            knob = self.scene.knob(obj) if 2.0 * float(half.min()) > HAND.open_gap else None
            if knob is not None and not neck:
                # too wide for the open fingers about its body (a moka pot: a finger would come down on its corner
                # and push it aside): by the knob on its top, the fingertips just over the rest of the top.
                # Everything else of the pot stands lower, so nothing meets the fingers on the way down.
                xy, rest_top = knob
                return np.array([xy[0], xy[1], rest_top + HAND.fingertip_drop + PICK.over_rest]), yaw, PICK.approach
            z = hi[2] - (HAND.palm + PICK.palm_margin if neck else PICK.wide_top_drop)
        else:
            z = max(center[2], lo[2] + PICK.short_over_bottom, hi[2] - PICK.short_under_top)
        return np.array([center[0], center[1], z]), yaw, PICK.approach

    def place_point(
        self, target: str, obj: str, slot: tuple[int, int] = ALONE
    ) -> tuple[np.ndarray, float, float, float]:
        """Release point of the gripper for the held ``obj`` over ``target`` (an object body or a region site).
        ``slot`` ``(k, n)``: ``obj`` is the k-th of n objects that share ``target``; one object goes onto a target
        here (the skills' expert spreads several).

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
        if n > PLACE.offset_trust:
            offset *= PLACE.offset_trust / n
        clearance = -np.inf
        top = -np.inf
        if target in sites:
            site = sites[target]
            p = self.scene.site_pos(target)
            size = np.asarray(getattr(site, "size", [0.0, 0.0, 0.0]), dtype=np.float64)
            parent = getattr(site, "parent_name", None)
            if target.endswith("contain_region") and parent:
                # into a container: the bottom of the region, but the hand must stay above the walls
                surface = p[2] - size[2] + PLACE.region_floor if len(size) > 2 else p[2]
                top = self.scene.box(parent)[1][2]
                clearance = top - PLACE.under_wall_top + PLACE.over_wall_top
            else:
                surface = p[2]
            xy = p[:2]
        else:
            lo, hi = self.scene.box(target)
            surface, xy = hi[2], (lo[:2] + hi[:2]) / 2.0
        z = max(surface + hang + PLACE.over_surface, clearance)
        # carry high enough that the hanging object clears the target's rim (a basket wall, a plate's edge)
        carry = max(z + PLACE.carry_over_release, max(top, surface) + hang + PLACE.carry_over_rim)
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
    def pick(self, obj: str, grasp: Grasp = UPRIGHT) -> PickResult:
        """Grasp and lift ``obj``, the hand held as ``grasp`` says; lifted when it came up with the gripper."""
        _, yaw, _ = self.grasp_plan(obj, grasp)
        self.yaw = yaw

        # line up precisely above the object before going down: the open fingers clear a can by under a centimetre.
        # The target is re-read every step: objects settle during the first steps of an episode.
        def hover() -> np.ndarray:
            # high enough that the fingertips pass over the object's top: a tall bottle is knocked over otherwise
            p = self.grasp_plan(obj, grasp)[0]
            return np.array(
                [p[0], p[1], max(p[2] + PICK.hover_over_grasp, self.scene.box(obj)[1][2] + PICK.hover_over_top)]
            )

        via = self.approach_height(obj, hover())
        if via is not None:
            # something tall stands beside the object on the way down: come in above it, then go straight down
            self.move(lambda: np.array([*hover()[:2], via]), tol=PICK.via_tol, overshoot=True, grasp=grasp)
        self.move(hover, tol=PICK.hover_tol, overshoot=via is None, grasp=grasp)
        if self.stopped_over(obj, hover(), grasp):
            return PickResult(lifted=False, stopped_over=True)
        self.line_up(hover, grasp=grasp)
        self.pause()
        pt, yaw, _ = self.grasp_plan(obj, grasp)
        self.yaw = yaw
        self.move(pt, tol=PICK.down_tol, precise=True, max_steps=PICK.down_steps, grasp=grasp)
        self.watch_hand()
        z0 = self.scene.box(obj)[0][2]
        # close, watch the fingers until they stop, then react: the still time is the fingers' time plus a reaction
        # time at least as long, so a copy re-timed to 2x (half the still time) still lifts a closed grasp
        self.gripper = GRIP_CLOSE
        self.watch_fingers()
        self.hold(self.pace.dwell("grasp"))
        self.weak_grip = self.scene.gripper_width() < GRIP.weak
        slide = self.lift_clearance(obj, pt)
        if slide.any():
            # drag it out from under what stands over it, just off the table, then lift
            pt = pt + slide
            drag = pt + np.array([0.0, 0.0, PICK.drag_height])
            self.move(drag, tol=PICK.drag_tol, precise=True, max_steps=PICK.drag_steps, grasp=grasp)
        lift = pt + np.array([0.0, 0.0, PICK.lift])
        self.move(lift, tol=PICK.lift_tol, scale=PICK.lift_speed, max_steps=PICK.lift_steps, grasp=grasp)
        # came up with the hand, and the fingers did not close on nothing (a rim pinched between them reads more)
        lifted = self.scene.box(obj)[0][2] > z0 + PICK.lifted and self.scene.gripper_width() > GRIP.empty
        return PickResult(lifted=bool(lifted))

    def approach_height(self, obj: str, hover: np.ndarray) -> float | None:
        """Height to come in at above ``hover`` before going down to grasp ``obj``, or None for the straight move:
        None here (the skills' expert checks the neighbours on the way,
        :func:`tempovla.expert.geometry.approach_height`)."""
        return None

    def stopped_over(self, obj: str, hover: np.ndarray, grasp: Grasp = UPRIGHT) -> bool:
        """Whether the pick of ``obj`` (the hand held as ``grasp``) gives up at once, the hand having stopped above its
        ``hover`` point: never here (the skills' expert gives up on an open drawer's front:
        ``SkillExpert.stopped_over``)."""
        return False

    def lift_clearance(self, obj: str, pt: np.ndarray) -> np.ndarray:
        """World shift (3,) to slide ``obj``, gripped at ``pt``, before lifting it: none here (the scenes of
        libero_object and libero_spatial have nothing standing over an object; the skills' expert has drawers)."""
        return np.zeros(3)

    def place(self, obj: str, target: str, slot: tuple[int, int] = ALONE) -> None:
        """Carry the held ``obj`` above ``target`` (to its spot ``slot``, see :meth:`place_point`), lower it and
        release."""
        release, surface, clearance, carry = self.place_point(target, obj, slot)
        pos, _ = self.env.eef_pose()
        carry_z = max(carry, pos[2])
        # a tall object held by its neck swings about the finger axis when the hand accelerates hard: carry it gently
        lo, hi = self.scene.box(obj)
        gentle = PLACE.gentle_speed if hi[2] - lo[2] > SHAPE.tall else 1.0
        self.move(
            lambda: np.array([release[0], release[1], carry_z]),
            tol=PLACE.carry_tol,
            overshoot=gentle == 1.0,
            scale=gentle,
            max_steps=PLACE.carry_steps,
        )
        if not self.weak_grip:
            self.pause()

        # a tall bottle let go above a support narrower than itself tips over (off a wine rack's cradle): it goes
        # down until it nearly touches; anything else (a moka pot onto the stove goes over when set down that low)
        # is let go a little higher
        narrow = self._support_half_width(target) < float(np.min(hi[:2] - lo[:2])) / 2.0
        onto_cradle = hi[2] - lo[2] > SHAPE.tall and narrow
        gap = PLACE.cradle_gap if onto_cradle else PLACE.release_gap

        def lower() -> np.ndarray:
            # lower until the object's own bottom is just above the surface: pressing a held object into a thin
            # container bottom can push it through, and a slipped grasp makes the gripper height a poor guide
            p, _ = self.env.eef_pose()
            bottom = self.scene.box(obj)[0][2]
            # onto a cradle narrower than the object, aim it as it hangs now: a bottle held by its neck shifts in
            # the fingers during the carry, so the offset read at the start no longer holds
            xy = self.place_point(target, obj, slot)[0][:2] if onto_cradle else release[:2]
            return np.array([xy[0], xy[1], max(p[2] + surface + gap - bottom, clearance)])

        self.move(lower, tol=PLACE.lower_tol, precise=True, max_steps=PLACE.lower_steps)
        self.watch_hand()
        # do not pull away before the fingers have let go (a tall bottle held by its neck gets dragged out otherwise),
        # and then only after a reaction time: the same headroom for re-timing as at the grasp
        self.gripper = GRIP_OPEN
        self.weak_grip = False
        self.watch_fingers()
        self.hold(self.pace.dwell("release"))
        pos, _ = self.env.eef_pose()
        self.move(pos + np.array([0.0, 0.0, PLACE.rise]), tol=PLACE.rise_tol, max_steps=PLACE.rise_steps)
