"""Pick-and-place with the scene's clutter in view: rim grasps, drawers overhead, shared targets."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tempovla.expert.geometry import (
    EMPTY_GRIP,
    FLAT_HEIGHT,
    GRIP_OPEN,
    HAND_HEIGHT,
    OPEN_FINGERS,
    OVERHANG_LIFT,
    approach_height,
    corners_xy,
    hand_clearance_shift,
    overhang_slide,
    overhanging,
    rim_side_clear_of_handle,
    yaw_for_axis,
)


class PickPlaceSkill:
    """Pick-and-place with the scene's clutter in view (a mixin of :class:`~tempovla.expert.skills.SkillExpert`)."""

    def pick_place(self, obj: str, target: str) -> None:
        """The base skill's pick (retried once) and place, with one more waypoint: straight up to the carry height
        when the target stands higher than the lift (a drawer's walls, the top of a cabinet), since the straight
        line from the lift to above the target would sweep the held object through the fixture's edge."""
        drawer_lean = None  # the retry's lean when the upright hand stopped on an open drawer's front
        for attempt in range(2):
            try:
                if self.pick(obj):
                    break
            finally:
                self.tilt = None
            pos, _ = self.env.eef_pose()
            pt = self.grasp_plan(obj)[0]
            on_drawer = self._stopped_on_drawer
            self._stopped_on_drawer = False
            self.hold(6, gripper=GRIP_OPEN)
            self.move(pos + np.array([0.0, 0.0, 0.06]), tol=0.015, max_steps=30)
            if attempt == 1:
                return
            if pos[2] > pt[2] + 0.02:
                # the hand stopped well above the grasp: the object lies beyond an upright hand's reach
                self.tilt = self._tilt_toward(pt, 0.5)
                drawer_lean = self.tilt if on_drawer else None
        carry = self.place_point(target, obj)[3]
        pos, _ = self.env.eef_pose()
        if carry > pos[2] + 0.02:
            # a weak grip (a bowl by its rim) creeps out of the fingers with every step it hangs: lift at the
            # pick's own pace; anything held firmly goes up gently
            scale = 0.8 if self.weak_grip else 0.4
            # a retry leaned because the upright hand stopped on an open drawer's front stays leaned up to the
            # carry height: straightened on the lift under the drawer, the loaded wrist's turn swung the hand 5 cm
            # aside and the lift stalled (libero_goal task 3, seed 61 attempt 24)
            self.tilt = drawer_lean
            try:
                self.move(np.array([pos[0], pos[1], carry]), tol=0.015, scale=scale, max_steps=100)
            finally:
                self.tilt = None
            if self.scene.gripper_width() < EMPTY_GRIP:
                # the object slipped out on the way up (a bowl by its rim, libero_goal task 3): carrying on would
                # aim the place from where it now lies, with an empty hand; a person opens and starts over, and the
                # plan's retry of this step picks it again
                self.hold(6, gripper=GRIP_OPEN)
                return
        self.place(obj, target)

    def grasp_plan(self, obj: str) -> tuple[np.ndarray, float, float]:
        """As the base skill, except that an object wider than the open fingers everywhere (a mug) is held by its
        rim, like a bowl, and that a grasp across the middle moves away from neighbours: along the finger axis
        from one an open finger would land on, and, for a flat object, across it from one the hand's body would
        come down on."""
        pt, yaw, up = super().grasp_plan(obj)
        half, axes = self.scene.local_extent(obj)
        lo, hi = self.scene.box(obj)
        center = (lo + hi) / 2.0
        middle = float(np.linalg.norm(pt[:2] - center[:2])) < 1e-6  # the base skill grips across the middle
        if middle and 2.0 * float(half.min()) > OPEN_FINGERS and hi[2] - lo[2] < 0.13:
            if self.rim_side is not None:
                pt, yaw = self._rim_grasp(obj, self.rim_side, float(half.min()), lo, hi)
                return pt, yaw, up
            radius = float(min(half.min(), (hi[0] - lo[0]) / 2.0))
            pt = np.array([center[0] - (radius - 0.017), center[1], hi[2] - 0.028])
            return pt, yaw_for_axis(np.array([-1.0, 0.0])), up
        if middle:
            # the neighbours' boxes, read once for both shifts (this runs at every step of an approach)
            neighbours = self._neighbour_boxes(obj)
            pt = pt + self._clutter_shift(pt, yaw, neighbours)
            if hi[2] - lo[2] < FLAT_HEIGHT:  # gripped a centimetre over the table: the hand's body is low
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

    def stopped_over(self, obj: str, hover: np.ndarray) -> bool:
        """An upright hand stopped 2 cm or more above its ``hover`` point with an open drawer over its footprint at
        the grasp has met the drawer's front on the way down (libero_goal task 3, traced: 6-7 cm up, on its front
        panel); going on down, it closed on nothing and lifted for 200 steps before the leaned retry. It gives up at
        once, and :meth:`pick_place`'s retry leans."""
        pos, _ = self.env.eef_pose()
        if self.tilt is not None or pos[2] < hover[2] + 0.02:
            return False
        pt, yaw, _ = self.grasp_plan(obj)
        self._stopped_on_drawer = bool(overhanging(pt, yaw, self._drawer_boxes(), HAND_HEIGHT))
        return self._stopped_on_drawer

    def lift_clearance(self, obj: str, pt: np.ndarray) -> np.ndarray:
        """Slide ``obj`` out from under an open drawer before lifting it (:func:`overhang_slide`); no slide when
        every direction is blocked (by a neighbour, or longer than :data:`MAX_SLIDE`)."""
        slide = overhang_slide(
            pt, self.yaw, self._drawer_boxes(), self.scene.box(obj), self._neighbour_boxes(obj), OVERHANG_LIFT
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
        pt = centre + u * (radius - 0.017)
        return np.array([pt[0], pt[1], hi[2] - 0.028]), yaw_for_axis(u)

    def _clutter_shift(
        self, pt: np.ndarray, yaw: float, neighbours: Sequence[tuple[np.ndarray, np.ndarray]]
    ) -> np.ndarray:
        """Shift a grasp along the finger axis, away from a neighbour (its box in ``neighbours``) that an open
        finger would land on (the cream cheese beside the milk): the fingers open 4 cm either side of the grasp,
        and closing still centres the object between them."""
        axis = np.array([-np.sin(yaw), np.cos(yaw)])  # R_DOWN's finger axis (world +y) turned by yaw
        side = np.array([-axis[1], axis[0]])
        reach = 0.045  # an open finger's outer face from the grasp point
        room = {}
        for sign in (1.0, -1.0):
            free = reach
            for olo, ohi in neighbours:
                if ohi[2] < pt[2] - 0.01:
                    continue  # below the fingers' height
                corners = corners_xy(olo, ohi, pt)
                along, across = corners @ axis * sign, corners @ side
                if across.max() < -0.012 or across.min() > 0.012 or along.max() < 0:
                    continue  # not in the finger's path
                free = min(free, max(float(along.min()), 0.0))
            room[sign] = free
        shift = float(np.clip((room[1.0] - room[-1.0]) / 2.0, -0.013, 0.013)) if min(room.values()) < reach else 0.0
        return np.array([axis[0] * shift, axis[1] * shift, 0.0])

    def place_point(self, target: str, obj: str) -> tuple[np.ndarray, float, float, float]:
        """As the base skill, plus: into a drawer, onto its floor, in the part that stands out of the cabinet and
        over its walls; several objects onto one target, each to its own spot."""
        release, surface, clearance, carry = super().place_point(target, obj)
        thing = self.things.get(target)
        sites = self.env.raw.object_sites_dict
        if thing is not None and thing.kind == "drawer":
            p = self.scene.site_pos(target)
            half = np.abs(np.asarray(self.env.sim.data.get_site_xmat(target)) @ np.asarray(sites[target].size))
            surface = float(p[2] - half[2] + 0.008)
            art = self.articulation(target)
            out = self._opening_dir(art)
            handle = self._handle(art, out)
            # the drawer's front wall is just inside the handle; the cabinet's front is where the wall is when shut
            wall = float(handle @ out) - 0.03
            front = wall - abs(art.q - art.q_close)
            shift = ((wall + front) / 2.0 - float(p @ out)) * out
            release = release + np.array([shift[0], shift[1], 0.0])
            top = self._body_box(art.body)[1][2]
            olo, _ = self.scene.box(obj)
            pos, _ = self.env.eef_pose()
            hang = max(pos[2] - olo[2], 0.0)
            release[2] = max(surface + hang + 0.015, clearance)
            carry = max(carry, top + hang + 0.03)
        k, n = self._slot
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
        if abs(half[0] - half[1]) < 0.01:
            u = np.array([1.0, 1.0]) / np.sqrt(2.0)
        else:
            u = np.eye(2)[int(np.argmax(half))]
        spacing = width + 0.01
        along = (k - (n - 1) / 2.0) * spacing
        limit = float(np.min(half / np.maximum(np.abs(u), 1e-9))) - 0.01
        along = float(np.clip(along, -limit, limit))
        return np.array([u[0] * along, u[1] * along, 0.0])
