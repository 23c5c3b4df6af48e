"""Opening and closing a door: push its free edge along the arc around the hinge."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tempovla.expert.geometry import GRIP_CLOSE, GRIP_OPEN, unit


@dataclass(frozen=True)
class DoorTuning:
    """How the door skill pushes a door along its arc with the closed fingers (m, rad, steps)."""

    under_middle: float = 0.02  # the fingers push this far under the middle height of the door's geoms
    radius: float = 0.8  # the push point's distance from the hinge, as a fraction of the door's length
    behind: float = 0.06  # the push starts this far behind the door's surface, on the side it moves away from
    close_steps: int = 4  # steps the fingers are held closing before the push
    over: float = 0.05  # the hand comes in this far over the door's top
    over_tol: float = 0.015  # tolerance of that move
    start_tol: float = 0.012  # tolerance of the move down to the push's start
    start_steps: int = 60  # its step budget
    lead: float = 0.3  # rad: the push aims this far ahead of the door's free edge along the arc
    done_tol: float = 0.003  # the door this near its goal position is there
    push_speed: float = 0.6  # speed scale of the push
    push_steps: int = 160  # its step budget
    tangent_step: float = 0.05  # rad: the arc step that gives the door's direction of motion at the end
    back_out: float = 0.05  # the hand backs away from the door this far
    back_out_up: float = 0.08  # and rises this far


#: How the door skill swings.
DOOR = DoorTuning()


class DoorSkill:
    """Opening and closing a door (a mixin of :class:`~tempovla.expert.skills.SkillExpert`)."""

    def swing(self, name: str, *, opening: bool) -> None:
        """Push a hinged door along its arc with the closed fingers, from the side it moves away from."""
        art = self.articulation(name)
        d = self.scene.d
        geoms = self._geoms(art.body)
        axis_z = float(np.sign(art.axis[2])) or 1.0
        q_goal = art.q_open if opening else art.q_close
        turn = np.sign(q_goal - art.q) * axis_z  # +1: the door turns counter-clockwise seen from above

        def radial(g: int) -> np.ndarray:
            v = np.array(d.geom_xpos[g] - art.anchor)
            v[2] = 0.0
            return v

        far = max(geoms, key=lambda g: float(np.linalg.norm(radial(g))))
        length = float(np.linalg.norm(radial(far)))
        zs = [float(d.geom_xpos[g][2]) for g in geoms]
        hi = self._body_box(art.body)[1]
        z = float(np.mean(zs)) - DOOR.under_middle
        r = DOOR.radius * length

        def at(angle: float, behind: float) -> np.ndarray:
            u = np.array([np.cos(angle), np.sin(angle), 0.0])
            t = turn * np.array([-np.sin(angle), np.cos(angle), 0.0])  # the way the door surface moves
            p = art.anchor + u * r - t * behind
            return np.array([p[0], p[1], z])

        def angle_now() -> float:
            v = radial(far)
            return float(np.arctan2(v[1], v[0]))

        def q_now() -> float:
            return float(d.qpos[art.qpos_addr])

        self.yaw = 0.0
        self.hold(DOOR.close_steps, gripper=GRIP_CLOSE)
        start = at(angle_now(), DOOR.behind)
        self.move(np.array([start[0], start[1], hi[2] + DOOR.over]), tol=DOOR.over_tol, overshoot=True)
        self.move(start, tol=DOOR.start_tol, precise=True, max_steps=DOOR.start_steps)
        self.pause()
        lead = DOOR.lead * turn

        def done() -> bool:
            return abs(q_now() - q_goal) < DOOR.done_tol or self.holds(("open" if opening else "close", name))

        self._drive(lambda: at(angle_now() + lead, 0.0), done, scale=DOOR.push_speed, max_steps=DOOR.push_steps)
        t = at(angle_now(), 0.0) - at(angle_now() - DOOR.tangent_step * turn, 0.0)
        self._retreat(-unit(t), DOOR.back_out, DOOR.back_out_up)
        self.gripper = GRIP_OPEN
