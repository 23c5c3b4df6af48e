"""Carrying an object through a doorway (a mug into the microwave), the fingers leaning in."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tempovla.expert.geometry import GRIP_CLOSE, GRIP_OPEN, Grasp, corners_xy, doorway_middle, unit


@dataclass(frozen=True)
class InsertTuning:
    """How the insert skill carries an object through a doorway, lets it go and pushes it in (m, rad, steps)."""

    lean: float = 0.9  # rad: how far the fingers lean into the doorway, from the grasp to the release
    clearance: float = 0.025  # the carried object's bottom over the region's bottom through the doorway
    over_door: float = 0.04  # the leaned hand rises this far over the open door's top before carrying on
    door_rise: float = 0.05  # the hand's way to the object goes this far over the open door
    door_rise_tol: float = 0.015  # tolerance of the moves over the door
    above_grasp: float = 0.08  # and at least this far over the grasp point
    open_steps: int = 6  # steps the fingers are held opening after a failed pick
    retreat_up: float = 0.06  # how far the hand rises after a failed pick, and when it leaves
    mouth_out: float = 0.04  # the hand comes down this far in front of the doorway's mouth (beyond the object)
    way_in: float = 0.02  # the way in is checked up to this far inside the doorway
    transit_band: float = 0.01  # a hand this far under the transit height first rises straight up
    transit_tol: float = 0.012  # tolerance of the moves at the transit height
    mouth_speed: float = 0.7  # speed scale of the carry to above the mouth
    mouth_tol: float = 0.01  # tolerance of the move down at the mouth
    settle_tol: float = 0.005  # tolerance of the second move there, which takes up the overshoot
    settle_steps: int = 30  # its step budget
    deep_of_centre: float = 0.01  # the object goes in to this far short of the region's centre
    deep_tol: float = 0.01  # tolerance of the move in
    deep_speed: float = 0.5  # speed scale of the move in
    deep_steps: int = 90  # its step budget
    set_down: float = 0.02  # the hand goes this far down before the release
    set_down_tol: float = 0.006  # tolerance of that move
    set_down_steps: int = 20  # its step budget
    release_hold: tuple[int, int] = (6, 10)  # range of the steps the fingers are held opening at the release
    open_wait: int = 20  # the most steps waited for the fingers to open
    opened: float = 0.07  # fingers wider than this are open
    finger_out: float = 0.03  # the hand backs off this much (under the cup's radius) before lifting the finger out
    back_out: float = 0.04  # then backs out of the doorway this far
    inside_back_out: float = 0.03  # an object all the way in: the hand leaves this far out
    close_steps: int = 4  # steps the fingers are held closing for the push
    push_height: float = 0.03  # the closed fingertips push this far over the object's bottom
    push_behind: float = 0.03  # from this far behind the object
    push_tol: float = 0.012  # tolerance of the move to above the push's start
    push_down_tol: float = 0.01  # tolerance of the move down to it
    push_down_steps: int = 40  # its step budget
    push_ahead: float = 0.05  # the push's target runs this far ahead of the hand
    push_speed: float = 0.4  # speed scale of the push
    push_steps: int = 60  # its step budget
    push_back_out: float = 0.06  # after the push the hand backs out this far
    inside_margin: float = 0.005  # the whole object is this far past the doorway when it is inside


#: How the insert skill goes.
INSERT = InsertTuning()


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
        if pos[2] < door_top + INSERT.door_rise:
            self.move(np.array([pos[0], pos[1], door_top + INSERT.door_rise]), tol=INSERT.door_rise_tol)
        # a rim-held object is gripped on its trailing side: the cup goes through the doorway ahead of the hand,
        # which meets the fixture's top slab a few centimetres before the doorway
        trailing = Grasp(rim_side=-inward[:2])
        above = self.grasp_plan(obj, trailing)[0]
        over = max(door_top + INSERT.door_rise, above[2] + INSERT.above_grasp)
        self.move(np.array([above[0], above[1], over]), tol=INSERT.door_rise_tol)
        # gripped with the fingers already leaning into the doorway, the cup hangs upright while the hand leans (the
        # finger pads' friction, 2.0, holds a pinch 52 degrees off the wall's normal). Gripped upright and leaned at
        # the mouth, the lean goes into the cup: let go tilted, at its tipping angle, it falls back out of the
        # doorway (docs/testbed.md, *the mug gripped leaning*)
        leaning = Grasp(tilt=self._tilt_toward(p + inward, INSERT.lean))
        if not self.pick(obj, replace(leaning, rim_side=trailing.rim_side)):
            self.hold(INSERT.open_steps, gripper=GRIP_OPEN)
            self._retreat(np.zeros(3), 0.0, INSERT.retreat_up, grasp=leaning)
            return
        if self._carry_in(obj, target, door, p, inward, extent, floor, door_top, leaning):
            return
        self._retreat(-inward, 0.0, INSERT.retreat_up)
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
        leaning: Grasp,
    ) -> bool:
        """Carry the held ``obj`` (the hand leaning as the pick's ``leaning`` holds it) through the doorway of the
        fixture ``door`` onto the floor of ``target`` (centred at ``p``, ``extent`` deep from its doorway along
        ``inward``, its bottom at ``floor``), let it go and push it the rest of the way in. True when it was all the
        way in after the release (the hand has backed out)."""
        lo, hi = self.scene.box(obj)
        pos, _ = self.env.eef_pose()
        hang = max(pos[2] - lo[2], 0.0)
        size = float(abs((hi[:2] - lo[:2]) @ np.abs(inward[:2]))) / 2.0
        # the cup's own centre, not its box's (the handle pulls that aside), is what has to clear the walls
        grip_off = pos[:2] - self.scene.cup_centre(obj)
        z = floor + hang + INSERT.clearance
        way = (
            -(extent + size + INSERT.mouth_out),
            -extent + INSERT.way_in,
        )  # from the mouth to just inside the doorway
        bottom = floor + INSERT.clearance
        shift = doorway_middle(self.scene.geom_boxes(door), p, inward, way, bottom, bottom + float(hi[2] - lo[2]))
        # the hand comes down at the mouth in front of the region's centre, and the cup goes in along the middle:
        # shifted before the mouth, the leaned hand's far end would meet the open door beside it
        mouth = p - inward * (extent + size + INSERT.mouth_out)
        hand_at_mouth = mouth[:2] + grip_off
        p = p + np.array([-inward[1], inward[0], 0.0]) * shift
        # the fingers lean into the doorway: the hand trails them and stays out from under the fixture's top
        lean = Grasp(tilt=self._tilt_toward(p + inward, INSERT.lean))
        transit = max(z, pos[2], door_top + INSERT.over_door)
        if pos[2] < transit - INSERT.transit_band:
            # straight up over the open door first: on a way to the mouth that rises as it goes over, the leaned
            # hand's far end meets the door's top edge and the carry stalls
            self.move(np.array([pos[0], pos[1], transit]), tol=INSERT.transit_tol, grasp=leaning)
        self.move(np.array([*hand_at_mouth, transit]), tol=INSERT.transit_tol, scale=INSERT.mouth_speed, grasp=leaning)
        at_mouth = np.array([*hand_at_mouth, z])
        self.move(at_mouth, tol=INSERT.mouth_tol, precise=True, grasp=lean)
        self.pause()
        # coming down, the hand overshoots by a few centimetres: the cup's bottom would catch the floor's front edge
        self.move(at_mouth, tol=INSERT.settle_tol, precise=True, max_steps=INSERT.settle_steps, grasp=lean)
        deep = p - inward * INSERT.deep_of_centre
        self.move(
            np.array([deep[0] + grip_off[0], deep[1] + grip_off[1], z]),
            tol=INSERT.deep_tol,
            scale=INSERT.deep_speed,
            max_steps=INSERT.deep_steps,
            grasp=lean,
        )
        pos, _ = self.env.eef_pose()
        down = pos - np.array([0.0, 0.0, INSERT.set_down])
        self.move(down, tol=INSERT.set_down_tol, precise=True, max_steps=INSERT.set_down_steps, grasp=lean)
        self.hold(int(self.rng.integers(*INSERT.release_hold)), gripper=GRIP_OPEN)
        for _ in range(INSERT.open_wait):
            if self.scene.gripper_width() > INSERT.opened:
                break
            self.hold(1)
        # the open inner finger stands in the cup, about its radius from the trailing wall: back off less than
        # that, lift it out, then back out (backing out at once, or closing the fingers there, drags the cup)
        self._retreat(-inward, INSERT.finger_out, 0.0, grasp=lean)
        self._retreat(np.zeros(3), 0.0, INSERT.retreat_up, grasp=lean)
        self._retreat(-inward, INSERT.back_out, 0.0, grasp=lean)
        if self.holds(("in", obj, target)) and self._inside(obj, p, inward, extent):
            self._retreat(-inward, INSERT.inside_back_out, INSERT.retreat_up, grasp=lean)
            return True
        # push it the rest of the way from behind, fingers closed and low
        lo, hi = self.scene.box(obj)
        c = (lo + hi) / 2.0
        self.hold(INSERT.close_steps, gripper=GRIP_CLOSE)
        back = np.array([c[0], c[1], lo[2] + INSERT.push_height + self._finger_drop()]) - inward * (
            size + INSERT.push_behind
        )
        pos, _ = self.env.eef_pose()
        self.move(np.array([back[0], back[1], max(pos[2], back[2])]), tol=INSERT.push_tol, grasp=lean)
        self.move(back, tol=INSERT.push_down_tol, precise=True, max_steps=INSERT.push_down_steps, grasp=lean)
        self._drive(
            lambda: self.env.eef_pose()[0] + inward * INSERT.push_ahead,
            lambda: self.holds(("in", obj, target)) and self._inside(obj, p, inward, extent),
            scale=INSERT.push_speed,
            max_steps=INSERT.push_steps,
            grasp=lean,
        )
        self._retreat(-inward, INSERT.push_back_out, 0.0, grasp=lean)
        return False

    def _inside(self, obj: str, p: np.ndarray, inward: np.ndarray, extent: float) -> bool:
        """Whether the whole object is past the doorway (LIBERO's ``in`` looks at its centre only, and a door
        closing on an object half in would push it back out)."""
        lo, hi = self.scene.box(obj)
        corners = corners_xy(lo, hi, p)
        return bool((corners @ inward[:2]).min() > -extent + INSERT.inside_margin)
