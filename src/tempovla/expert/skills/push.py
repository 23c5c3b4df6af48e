"""Sliding a flat object (a plate) across the table onto a region, pressed on from above."""

from __future__ import annotations

import numpy as np

from tempovla.expert.geometry import GRIP_CLOSE, GRIP_OPEN, unit, yaw_for_axis

#: A push (a slide): how far behind the object's centre (m) the closed fingertips press down on it, how hard (the
#: downward action while sliding), at most how many slides, how near the region's centre (m) counts as there, and how
#: far (m) the hand may drift from the object's centre before the slide has lost it.
PUSH_BEHIND = 0.01
PUSH_PRESS = 0.15
PUSH_SLIDES = 3
PUSH_ARRIVED = 0.012
PUSH_LOST = 0.05
PUSH_SLIDE_STEPS = 200


class PushSkill:
    """Sliding a flat object (a plate) onto a region (a mixin of :class:`~tempovla.expert.skills.SkillExpert`)."""

    def _finger_drop(self) -> float:
        """How far the fingertips reach below the end-effector point (m)."""
        robot = self.env.raw.robots[0]
        names = [n for n in robot.gripper.contact_geoms if "finger" in n]
        pos, _ = self.env.eef_pose()
        lows = [float(self.scene.d.geom_xpos[self.env.sim.model.geom_name2id(n)][2]) for n in names]
        return max(0.0, pos[2] - min(lows)) if lows else 0.0

    def push(self, obj: str, target: str) -> None:
        """Slide a flat object across the table onto a region, as a person slides a plate: the closed fingertips
        pressed down on it (on a plate's floor, inside the rim) a centimetre behind its centre, and the hand moved
        toward the region. Pressed down, the fingertips drag the object by friction and, where they slip, meet the
        foot of its far rim, which they cannot ride up while they press.

        Pushed from behind instead, the fingers rode up a plate's sloped rim and over it, wedged under it and tipped
        it, or could not get down between it and the cabinet beside it (libero_goal task 5: testbed.md, *the plate
        slid, not pushed*). A slide whose hand drifts off the object ends, and the next goes down on it again."""
        goal = self.scene.site_pos(target)[:2]
        self.hold(4, gripper=GRIP_CLOSE)
        drop = self._finger_drop()
        for _ in range(PUSH_SLIDES):
            c = self._centre_xy(obj)
            if float(np.linalg.norm(goal - c)) < PUSH_ARRIVED:
                break
            way = unit(goal - c)
            self.yaw = yaw_for_axis(np.array([-way[1], way[0]]))  # both fingertips side by side across the way
            press = c - way * PUSH_BEHIND
            lo, hi = self.scene.box(obj)
            self.move(np.array([press[0], press[1], hi[2] + drop + 0.05]), tol=0.012, overshoot=True)
            # down to the table's height: the fingertips stop on the object and the move ends there
            self.move(np.array([press[0], press[1], lo[2] + drop]), tol=0.006, precise=True, max_steps=50)
            self._slide(obj, goal)
            self._retreat(np.zeros(3), 0.0, 0.05)
        self.gripper = GRIP_OPEN

    def _slide(self, obj: str, goal: np.ndarray) -> None:
        """Move the pressing hand toward ``goal`` until the object's centre is there or the hand has drifted off it."""
        for k in range(PUSH_SLIDE_STEPS):
            c = self._centre_xy(obj)
            err = goal - c
            dist = float(np.linalg.norm(err))
            pos, _ = self.env.eef_pose()
            if dist < PUSH_ARRIVED or float(np.linalg.norm(pos[:2] - c)) > PUSH_LOST:
                return
            mag = self.pace.speed(k, dist, scale=0.5)
            move = np.concatenate([err / max(dist, 1e-9) * mag, [-PUSH_PRESS]]) + self.pace.trans_noise(mag) * 0.4
            rot = self._rot_cmd(self._down()) + self.pace.rot_noise(mag)
            self._act(np.concatenate([move, rot, [self.gripper]]))

    def _centre_xy(self, obj: str) -> np.ndarray:
        lo, hi = self.scene.box(obj)
        return (lo[:2] + hi[:2]) / 2.0
