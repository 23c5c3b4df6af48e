"""Carrying an object through a doorway (a mug into the microwave), the fingers leaning in."""

from __future__ import annotations

import numpy as np

from tempovla.expert.geometry import GRIP_CLOSE, GRIP_OPEN, corners_xy, doorway_middle, unit

#: How far the fingers lean into a doorway (rad) when the insert skill carries an object through it.
INSERT_LEAN = 0.9
#: How high (m) over the region's bottom the carried object's bottom goes through the doorway. A cup gripped with
#: the fingers already leaning hangs upright (10.3 cm of the microwave's 14.4, whose floor stands 0.8 cm over the
#: region's bottom); at 4 cm, as the tilted cup was carried, an upright one's rim passes 0.9 cm under the top slab,
#: which the 10 degrees it swings in the grip take up. Measured on 12 placements: 1.8 cm 4 kept, 2.5 cm 10, 3.2 cm 8.
INSERT_CLEARANCE = 0.025
#: How far over the open door's top (m) the leaned hand rises, straight up, before it carries the object to the
#: doorway's mouth: leaned, the hand's far end hangs lower than the fingers' level and caught the door's top edge
#: (traced). Measured on seed 31's 50 placements: 0.04 kept 46, 0.07 kept 39.
INSERT_OVER_DOOR = 0.04


class InsertSkill:
    """Carrying an object through a doorway (a mixin of :class:`~tempovla.expert.skills.SkillExpert`)."""

    def insert(self, obj: str, target: str) -> None:
        """Put an object into a region inside a fixture with a door (the microwave): gripped with the fingers
        leaning into the doorway, carried over the open door to the doorway's mouth, in low through the middle of
        the doorway, released on the floor as deep as the hand fits under the fixture's top, then pushed further
        in with the closed fingers."""
        sites = self.env.raw.object_sites_dict
        door = self.things[target].parent
        assert door is not None
        p = self.scene.site_pos(target)
        half = np.abs(np.asarray(self.env.sim.data.get_site_xmat(target)) @ np.asarray(sites[target].size))
        art = self.articulation(door)
        # the doorway is the region's face nearest the door's hinge (a door hangs at the edge of its doorway);
        # inward is the fixture's own horizontal axis through that face
        r = np.asarray(self.scene.d.xmat[self.scene.body_id(door)]).reshape(3, 3)

        def gap(a: np.ndarray) -> float:
            return abs(float((art.anchor - p)[:2] @ a[:2]) + float(half[:2] @ np.abs(a[:2])))

        inward = min((r[:, 0], -r[:, 0], r[:, 1], -r[:, 1]), key=gap).copy()
        inward[2] = 0.0
        inward = unit(inward)
        extent = float(abs(half[:2] @ np.abs(inward[:2])))
        floor = float(p[2] - half[2])
        # an open door stands out from the fixture as high as the fixture: the hand's way to the object goes over
        # it (a straight path from where the hand is swept the door shut, and the object with it)
        door_top = float(self._body_box(art.body)[1][2])
        pos, _ = self.env.eef_pose()
        if pos[2] < door_top + 0.05:
            self.move(np.array([pos[0], pos[1], door_top + 0.05]), tol=0.015)
        # a rim-held object is gripped on its trailing side: the cup goes through the doorway ahead of the hand,
        # which meets the fixture's top slab a few centimetres before the doorway
        self.rim_side = -inward[:2]
        above = self.grasp_plan(obj)[0]
        self.move(np.array([above[0], above[1], max(door_top + 0.05, above[2] + 0.08)]), tol=0.015)
        # gripped with the fingers already leaning into the doorway, the cup hangs upright while the hand leans (the
        # finger pads' friction, 2.0, holds a pinch 52 degrees off the wall's normal). Gripped upright and leaned at
        # the mouth, the lean went into the cup: let go 41-61 degrees tilted, at its tipping angle, it fell back out
        # of the doorway (docs/testbed.md, *the mug gripped leaning*)
        self.tilt = self._tilt_toward(p + inward, INSERT_LEAN)
        try:
            try:
                picked = self.pick(obj)
            finally:
                self.rim_side = None
            if not picked:
                self.hold(6, gripper=GRIP_OPEN)
                self._retreat(np.zeros(3), 0.0, 0.06)
                return
            if self._carry_in(obj, target, door, p, inward, extent, floor, door_top):
                return
        finally:
            self.tilt = None
        self._retreat(-inward, 0.0, 0.06)
        self.gripper = GRIP_OPEN

    def _carry_in(
        self,
        obj: str,
        target: str,
        door: str,
        p: np.ndarray,
        inward: np.ndarray,
        extent: float,
        floor: float,
        door_top: float,
    ) -> bool:
        """Carry the held ``obj`` (the hand leaning) through the doorway of the fixture ``door`` onto the floor of
        ``target`` (centred at ``p``, ``extent`` deep from its doorway along ``inward``, its bottom at ``floor``), let
        it go and push it the rest of the way in. True when it was all the way in after the release (the hand has
        backed out)."""
        lo, hi = self.scene.box(obj)
        pos, _ = self.env.eef_pose()
        hang = max(pos[2] - lo[2], 0.0)
        size = float(abs((hi[:2] - lo[:2]) @ np.abs(inward[:2]))) / 2.0
        # the cup's own centre, not its box's (the handle pulls that aside), is what has to clear the walls
        grip_off = pos[:2] - self.scene.cup_centre(obj)
        z = floor + hang + INSERT_CLEARANCE
        way = (-(extent + size + 0.04), -extent + 0.02)  # from the mouth to just inside the doorway
        bottom = floor + INSERT_CLEARANCE
        shift = doorway_middle(self.scene.geom_boxes(door), p, inward, way, bottom, bottom + float(hi[2] - lo[2]))
        # the hand comes down at the mouth in front of the region's centre, and the cup goes in along the middle:
        # shifted before the mouth, the leaned hand's far end met the open door beside it (traced)
        mouth = p - inward * (extent + size + 0.04)
        hand_at_mouth = mouth[:2] + grip_off
        p = p + np.array([-inward[1], inward[0], 0.0]) * shift
        # the fingers lean into the doorway: the hand trails them and stays out from under the fixture's top
        lean = self._tilt_toward(p + inward, INSERT_LEAN)
        transit = max(z, pos[2], door_top + INSERT_OVER_DOOR)
        if pos[2] < transit - 0.01:
            # straight up over the open door first: on a way to the mouth that rose as it went over, the leaned
            # hand's far end met the door's top edge and the carry stalled (seed 31 attempt 47, traced)
            self.move(np.array([pos[0], pos[1], transit]), tol=0.012)
        self.move(np.array([*hand_at_mouth, transit]), tol=0.012, scale=0.7)
        self.tilt = lean
        at_mouth = np.array([*hand_at_mouth, z])
        self.move(at_mouth, tol=0.01, precise=True)
        self.pause()
        # coming down, the hand overshoots by up to 3 cm (traced): the cup's bottom then caught the floor's front edge
        self.move(at_mouth, tol=0.005, precise=True, max_steps=30)
        deep = p - inward * 0.01
        self.move(np.array([deep[0] + grip_off[0], deep[1] + grip_off[1], z]), tol=0.01, scale=0.5, max_steps=90)
        pos, _ = self.env.eef_pose()
        self.move(pos - np.array([0.0, 0.0, 0.02]), tol=0.006, precise=True, max_steps=20)
        self.hold(int(self.rng.integers(6, 10)), gripper=GRIP_OPEN)
        for _ in range(20):
            if self.scene.gripper_width() > 0.07:
                break
            self.hold(1)
        # the open inner finger stands in the cup, about its radius from the trailing wall: back off less than
        # that, lift it out, then back out (backing out at once, or closing the fingers there, drags the cup)
        self._retreat(-inward, 0.03, 0.0)
        self._retreat(np.zeros(3), 0.0, 0.06)
        self._retreat(-inward, 0.04, 0.0)
        if self.holds(("in", obj, target)) and self._inside(obj, p, inward, extent):
            self._retreat(-inward, 0.03, 0.06)
            return True
        # push it the rest of the way from behind, fingers closed and low
        lo, hi = self.scene.box(obj)
        c = (lo + hi) / 2.0
        self.hold(4, gripper=GRIP_CLOSE)
        back = np.array([c[0], c[1], lo[2] + 0.03 + self._finger_drop()]) - inward * (size + 0.03)
        pos, _ = self.env.eef_pose()
        self.move(np.array([back[0], back[1], max(pos[2], back[2])]), tol=0.012)
        self.move(back, tol=0.01, precise=True, max_steps=40)
        self._drive(
            lambda: self.env.eef_pose()[0] + inward * 0.05,
            lambda: self.holds(("in", obj, target)) and self._inside(obj, p, inward, extent),
            scale=0.4,
            max_steps=60,
        )
        self._retreat(-inward, 0.06, 0.0)
        return False

    def _inside(self, obj: str, p: np.ndarray, inward: np.ndarray, extent: float) -> bool:
        """Whether the whole object is past the doorway (LIBERO's ``in`` looks at its centre only, and a door
        closing on an object half in would push it back out)."""
        lo, hi = self.scene.box(obj)
        corners = corners_xy(lo, hi, p)
        return bool((corners @ inward[:2]).min() > -extent + 0.005)
