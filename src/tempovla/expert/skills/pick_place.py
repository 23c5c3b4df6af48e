"""Pick-and-place with the scene's clutter in view: rim grasps, drawers overhead, shared targets."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tempovla.expert.geometry import (
    CLEARANCE,
    GRIP,
    GRIP_OPEN,
    HAND,
    SHAPE,
    UPRIGHT,
    Grasp,
    approach_height,
    corners_xy,
    hand_clearance_shift,
    overhang_slide,
    overhanging,
    rim_side_clear_of_handle,
    yaw_for_axis,
)
from tempovla.expert.primitives import ALONE


@dataclass(frozen=True)
class PickPlaceTuning:
    """How the pick-and-place retries, lifts to the carry height, grips a rim and spreads objects (m, steps)."""

    picks: int = 2  # a pick that did not lift the object is tried once more
    open_steps: int = 6  # steps the fingers are held opening after a failed pick or a slipped object
    back_off: float = 0.06  # how far the hand rises after a failed pick
    back_off_tol: float = 0.015  # tolerance of that rise
    back_off_steps: int = 30  # its step budget
    beyond_reach: float = 0.02  # a hand stopped this far over the grasp point: the object lies beyond upright reach
    retry_lean: float = 0.5  # rad: how far the retry's fingers lean toward an object beyond upright reach
    carry_rise: float = 0.02  # a carry height this far over the hand is reached straight up first
    weak_lift_speed: float = 0.8  # speed scale of that lift for a weak grip (it creeps out as it hangs)
    firm_lift_speed: float = 0.4  # speed scale of that lift for a firm grip
    carry_lift_tol: float = 0.015  # tolerance of that lift
    carry_lift_steps: int = 100  # its step budget
    rim_height: float = 0.13  # an object lower than this and wider than the open fingers is held by its rim
    rim_inset: float = 0.017  # a rim grasp point inside the rim, fingers across the wall
    rim_drop: float = 0.028  # a rim grasp point under the top
    stopped_above: float = 0.02  # an upright hand stopped this far over its hover point has met something
    finger_face: float = 0.045  # an open finger's outer face from the grasp point along the finger axis
    under_fingers: float = 0.01  # a neighbour whose top is this far under the grasp point passes under the fingers
    finger_half_width: float = 0.012  # half a finger's width: a neighbour further aside is not in its path
    max_clutter_shift: float = 0.013  # the most a grasp moves along the finger axis away from a neighbour
    drawer_floor: float = 0.008  # a drawer's floor over its region site's lower face
    drawer_wall: float = 0.03  # the drawer's front wall inside its handle
    drawer_over_floor: float = 0.015  # into a drawer the object's bottom is let go this far over its floor
    drawer_carry: float = 0.03  # the hanging object is carried this far over the drawer's top
    square: float = 0.01  # a target whose half extents differ by less is square: objects spread along its diagonal
    slot_gap: float = 0.01  # the gap between objects that share a target
    slot_margin: float = 0.01  # how far inside the target's edge the outermost object goes


#: How the pick-and-place goes.
PICK_PLACE = PickPlaceTuning()


class PickPlaceSkill:
    """Pick-and-place with the scene's clutter in view (a mixin of :class:`~tempovla.expert.skills.SkillExpert`)."""

    def pick_place(self, obj: str, target: str, slot: tuple[int, int] = ALONE) -> None:
        """The base skill's pick (retried once) and place, with one more waypoint: straight up to the carry height
        when the target stands higher than the lift (a drawer's walls, the top of a cabinet), since the straight
        line from the lift to above the target would sweep the held object through the fixture's edge. ``slot``
        ``(k, n)``: ``obj`` is the k-th of n objects that share ``target`` (:meth:`place_point`)."""
        grasp = UPRIGHT
        drawer_lean = None  # the retry's lean when the upright hand stopped on an open drawer's front
        for attempt in range(PICK_PLACE.picks):
            picked = self.pick(obj, grasp)
            if picked:
                break
            pos, _ = self.env.eef_pose()
            pt = self.grasp_plan(obj)[0]
            self.hold(PICK_PLACE.open_steps, gripper=GRIP_OPEN)
            back_off = pos + np.array([0.0, 0.0, PICK_PLACE.back_off])
            self.move(back_off, tol=PICK_PLACE.back_off_tol, max_steps=PICK_PLACE.back_off_steps)
            if attempt == PICK_PLACE.picks - 1:
                return
            grasp = UPRIGHT
            if pos[2] > pt[2] + PICK_PLACE.beyond_reach:
                # the hand stopped well above the grasp: the object lies beyond an upright hand's reach
                grasp = Grasp(tilt=self._tilt_toward(pt, PICK_PLACE.retry_lean))
                drawer_lean = grasp.tilt if picked.stopped_over else None
        carry = self.place_point(target, obj, slot)[3]
        pos, _ = self.env.eef_pose()
        if carry > pos[2] + PICK_PLACE.carry_rise:
            # a weak grip (a bowl by its rim) creeps out of the fingers with every step it hangs: lift at the
            # pick's own pace; anything held firmly goes up gently
            scale = PICK_PLACE.weak_lift_speed if self.weak_grip else PICK_PLACE.firm_lift_speed
            # a retry leaned because the upright hand stopped on an open drawer's front stays leaned up to the
            # carry height: straightened on the lift under the drawer, the loaded wrist's turn swings the hand
            # aside and the lift stalls
            self.move(
                np.array([pos[0], pos[1], carry]),
                tol=PICK_PLACE.carry_lift_tol,
                scale=scale,
                max_steps=PICK_PLACE.carry_lift_steps,
                grasp=Grasp(tilt=drawer_lean),
            )
            if self.scene.gripper_width() < GRIP.empty:
                # the object slipped out on the way up (a bowl by its rim): carrying on would aim the place from
                # where it now lies, with an empty hand; a person opens and starts over, and the plan's retry of
                # this step picks it again
                self.hold(PICK_PLACE.open_steps, gripper=GRIP_OPEN)
                return
        self.place(obj, target, slot)

    def grasp_plan(self, obj: str, grasp: Grasp = UPRIGHT) -> tuple[np.ndarray, float, float]:
        """As the base skill, except that an object wider than the open fingers everywhere (a mug) is held by its
        rim, like a bowl, and that a grasp across the middle moves away from neighbours: along the finger axis
        from one an open finger would land on, and, for a flat object, across it from one the hand's body would
        come down on. A rim is gripped on ``grasp.rim_side`` when it is set."""
        pt, yaw, up = super().grasp_plan(obj, grasp)
        half, axes = self.scene.local_extent(obj)
        lo, hi = self.scene.box(obj)
        center = (lo + hi) / 2.0
        middle = float(np.linalg.norm(pt[:2] - center[:2])) < 1e-6  # the base skill grips across the middle
        if middle and 2.0 * float(half.min()) > HAND.open_fingers and hi[2] - lo[2] < PICK_PLACE.rim_height:
            if grasp.rim_side is not None:
                pt, yaw = self._rim_grasp(obj, grasp.rim_side, float(half.min()), lo, hi)
                return pt, yaw, up
            radius = float(min(half.min(), (hi[0] - lo[0]) / 2.0))
            pt = np.array([center[0] - (radius - PICK_PLACE.rim_inset), center[1], hi[2] - PICK_PLACE.rim_drop])
            return pt, yaw_for_axis(np.array([-1.0, 0.0])), up
        if middle:
            # the neighbours' boxes, read once for both shifts (this runs at every step of an approach)
            neighbours = self._neighbour_boxes(obj)
            pt = pt + self._clutter_shift(pt, yaw, neighbours)
            if hi[2] - lo[2] < SHAPE.flat_height:  # gripped a centimetre over the table: the hand's body is low
                across = np.array([np.cos(yaw), np.sin(yaw)])  # across the finger axis (its sign does not count)
                reach = float(np.abs(axes[:2, :].T @ across) @ half)  # how far the object reaches that way
                pt = pt + hand_clearance_shift(pt, yaw, neighbours, reach)
        return pt, yaw, up

    def approach_height(self, obj: str, hover: np.ndarray) -> float | None:
        """Come in above a neighbour the straight way down to ``hover`` would sweep the fingers through
        (:func:`approach_height`)."""
        pos, _ = self.env.eef_pose()
        return approach_height(pos, hover, self._neighbour_boxes(obj), self._drawer_boxes())

    def _drawer_boxes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The boxes of the scene's drawers (what can stand over an object once it is open)."""
        bodies = {self.articulation(n).body for n, t in self.things.items() if t.kind == "drawer"}
        return [self._body_box(b) for b in bodies]

    def stopped_over(self, obj: str, hover: np.ndarray, grasp: Grasp = UPRIGHT) -> bool:
        """An upright hand stopped ``PICK_PLACE.stopped_above`` or more above its ``hover`` point with an open drawer
        over its footprint at the grasp has met the drawer's front on the way down; going on down, it would close on
        nothing and lift before the leaned retry. It gives up at once, and :meth:`pick_place`'s retry leans."""
        pos, _ = self.env.eef_pose()
        if grasp.tilt is not None or pos[2] < hover[2] + PICK_PLACE.stopped_above:
            return False
        pt, yaw, _ = self.grasp_plan(obj, grasp)
        return bool(overhanging(pt, yaw, self._drawer_boxes(), HAND.height))

    def lift_clearance(self, obj: str, pt: np.ndarray) -> np.ndarray:
        """Slide ``obj`` out from under an open drawer before lifting it (:func:`overhang_slide`); no slide when
        every direction is blocked (by a neighbour, or longer than ``CLEARANCE.max_slide``)."""
        slide = overhang_slide(
            pt, self.yaw, self._drawer_boxes(), self.scene.box(obj), self._neighbour_boxes(obj), CLEARANCE.overhang_lift
        )
        return np.zeros(3) if slide is None else slide

    def _neighbour_boxes(self, obj: str) -> list[tuple[np.ndarray, np.ndarray]]:
        """The boxes of the scene's objects other than ``obj``."""
        return [self.scene.box(o) for o in self.env.raw.objects_dict if o != obj]

    def _rim_grasp(
        self, obj: str, side: np.ndarray, radius: float, lo: np.ndarray, hi: np.ndarray
    ) -> tuple[np.ndarray, float]:
        """Grasp point and yaw on the rim of the cup at ``side`` of its centre (``lo``, ``hi``: the mug's box),
        fingers across the wall, turned away from the handle: the handle is where the box centre is pulled from the
        cup's centre; a side within 60 degrees of it is turned 70 degrees away (the fingers would close on it)."""
        centre = self.scene.cup_centre(obj)
        u = rim_side_clear_of_handle(side, (lo[:2] + hi[:2]) / 2.0 - centre)
        pt = centre + u * (radius - PICK_PLACE.rim_inset)
        return np.array([pt[0], pt[1], hi[2] - PICK_PLACE.rim_drop]), yaw_for_axis(u)

    def _clutter_shift(
        self, pt: np.ndarray, yaw: float, neighbours: Sequence[tuple[np.ndarray, np.ndarray]]
    ) -> np.ndarray:
        """Shift a grasp along the finger axis, away from a neighbour (its box in ``neighbours``) that an open
        finger would land on (the cream cheese beside the milk): the fingers open 4 cm either side of the grasp,
        and closing still centres the object between them."""
        axis = np.array([-np.sin(yaw), np.cos(yaw)])  # R_DOWN's finger axis (world +y) turned by yaw
        side = np.array([-axis[1], axis[0]])
        reach = PICK_PLACE.finger_face
        room = {}
        for sign in (1.0, -1.0):
            free = reach
            for olo, ohi in neighbours:
                if ohi[2] < pt[2] - PICK_PLACE.under_fingers:
                    continue  # below the fingers' height
                corners = corners_xy(olo, ohi, pt)
                along, across = corners @ axis * sign, corners @ side
                width = PICK_PLACE.finger_half_width
                if across.max() < -width or across.min() > width or along.max() < 0:
                    continue  # not in the finger's path
                free = min(free, max(float(along.min()), 0.0))
            room[sign] = free
        most = PICK_PLACE.max_clutter_shift
        shift = float(np.clip((room[1.0] - room[-1.0]) / 2.0, -most, most)) if min(room.values()) < reach else 0.0
        return np.array([axis[0] * shift, axis[1] * shift, 0.0])

    def place_point(
        self, target: str, obj: str, slot: tuple[int, int] = ALONE
    ) -> tuple[np.ndarray, float, float, float]:
        """As the base skill, plus: into a drawer, onto its floor, in the part that stands out of the cabinet and
        over its walls; several objects onto one target, each to its own spot (``slot`` ``(k, n)``: the k-th of n)."""
        release, surface, clearance, carry = super().place_point(target, obj, slot)
        thing = self.things.get(target)
        sites = self.env.raw.object_sites_dict
        if thing is not None and thing.kind == "drawer":
            p = self.scene.site_pos(target)
            half = np.abs(np.asarray(self.env.sim.data.get_site_xmat(target)) @ np.asarray(sites[target].size))
            surface = float(p[2] - half[2] + PICK_PLACE.drawer_floor)
            art = self.articulation(target)
            out = self._opening_dir(art)
            handle = self._handle(art, out)
            # the drawer's front wall is just inside the handle; the cabinet's front is where the wall is when shut
            wall = float(handle @ out) - PICK_PLACE.drawer_wall
            front = wall - abs(art.q - art.q_close)
            shift = ((wall + front) / 2.0 - float(p @ out)) * out
            release = release + np.array([shift[0], shift[1], 0.0])
            top = self._body_box(art.body)[1][2]
            olo, _ = self.scene.box(obj)
            pos, _ = self.env.eef_pose()
            hang = max(pos[2] - olo[2], 0.0)
            release[2] = max(surface + hang + PICK_PLACE.drawer_over_floor, clearance)
            carry = max(carry, top + hang + PICK_PLACE.drawer_carry)
        k, n = slot
        if n > 1:
            release = release + self._slot_offset(target, obj, k, n)
        return release, surface, clearance, carry

    def _slot_offset(self, target: str, obj: str, k: int, n: int) -> np.ndarray:
        """Where the k-th of n objects sharing a target goes, relative to the target's centre: spread along the
        target's longer side, or its diagonal when it is square, as far apart as the objects are wide."""
        sites = self.env.raw.object_sites_dict
        if target in sites:
            half = np.abs(np.asarray(self.env.sim.data.get_site_xmat(target)) @ np.asarray(sites[target].size))[:2]
        else:
            lo, hi = self.scene.box(target)
            half = (hi[:2] - lo[:2]) / 2.0
        olo, ohi = self.scene.box(obj)
        width = float(np.min(ohi[:2] - olo[:2]))
        if abs(half[0] - half[1]) < PICK_PLACE.square:
            u = np.array([1.0, 1.0]) / np.sqrt(2.0)
        else:
            u = np.eye(2)[int(np.argmax(half))]
        spacing = width + PICK_PLACE.slot_gap
        along = (k - (n - 1) / 2.0) * spacing
        limit = float(np.min(half / np.maximum(np.abs(u), 1e-9))) - PICK_PLACE.slot_margin
        along = float(np.clip(along, -limit, limit))
        return np.array([u[0] * along, u[1] * along, 0.0])
