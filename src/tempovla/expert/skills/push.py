"""Sliding a flat object (a plate) across the table onto a region, pressed on from above."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tempovla.expert.geometry import GRIP_CLOSE, GRIP_OPEN, unit, yaw_for_axis


@dataclass(frozen=True)
class PushTuning:
    """How the push slides a flat object, the closed fingertips pressed on it (m, steps, action units)."""

    behind: float = 0.01  # the fingertips press down this far behind the object's centre
    press: float = 0.15  # how hard they press: the downward action while sliding
    slides: int = 3  # at most this many slides, each going down on the object again
    arrived: float = 0.012  # the object's centre this near the region's centre is there
    lost: float = 0.05  # a hand this far off the object's centre has lost it: the slide ends
    slide_steps: int = 200  # a slide's step budget
    close_steps: int = 4  # steps the fingers are held closing before the first slide
    over: float = 0.05  # the hand comes in this far over the object's top
    over_tol: float = 0.012  # tolerance of that move
    down_tol: float = 0.006  # tolerance of the move down onto the object
    down_steps: int = 50  # its step budget
    lift: float = 0.05  # the hand rises this far after a slide
    speed: float = 0.5  # speed scale of the slide
    noise: float = 0.4  # command-noise scale of the slide


#: How the push goes.
PUSH = PushTuning()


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

        Pushed from behind instead, the fingers ride up a plate's sloped rim and over it, wedge under it and tip it,
        or cannot get down between it and the cabinet beside it (testbed.md, *the plate slid, not pushed*). A slide
        whose hand drifts off the object ends, and the next goes down on it again."""
        goal = self.scene.site_pos(target)[:2]
        self.hold(PUSH.close_steps, gripper=GRIP_CLOSE)
        drop = self._finger_drop()
        for _ in range(PUSH.slides):
            c = self._centre_xy(obj)
            if float(np.linalg.norm(goal - c)) < PUSH.arrived:
                break
            way = unit(goal - c)
            self.yaw = yaw_for_axis(np.array([-way[1], way[0]]))  # both fingertips side by side across the way
            press = c - way * PUSH.behind
            lo, hi = self.scene.box(obj)
            self.move(np.array([press[0], press[1], hi[2] + drop + PUSH.over]), tol=PUSH.over_tol, overshoot=True)
            # down to the table's height: the fingertips stop on the object and the move ends there
            down = np.array([press[0], press[1], lo[2] + drop])
            self.move(down, tol=PUSH.down_tol, precise=True, max_steps=PUSH.down_steps)
            self._slide(obj, goal)
            self._retreat(np.zeros(3), 0.0, PUSH.lift)
        self.gripper = GRIP_OPEN

    def _slide(self, obj: str, goal: np.ndarray) -> None:
        """Move the pressing hand toward ``goal`` until the object's centre is there or the hand has drifted off it."""
        for k in range(PUSH.slide_steps):
            c = self._centre_xy(obj)
            err = goal - c
            dist = float(np.linalg.norm(err))
            pos, _ = self.env.eef_pose()
            if dist < PUSH.arrived or float(np.linalg.norm(pos[:2] - c)) > PUSH.lost:
                return
            mag = self.pace.speed(k, dist, scale=PUSH.speed)
            move = (
                np.concatenate([err / max(dist, 1e-9) * mag, [-PUSH.press]]) + self.pace.trans_noise(mag) * PUSH.noise
            )
            rot = self._rot_cmd(self._down()) + self.pace.rot_noise(mag)
            self._act(np.concatenate([move, rot, [self.gripper]]))

    def _centre_xy(self, obj: str) -> np.ndarray:
        lo, hi = self.scene.box(obj)
        return (lo[:2] + hi[:2]) / 2.0
