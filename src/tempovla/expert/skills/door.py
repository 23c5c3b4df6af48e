"""Opening and closing a door: push its free edge along the arc around the hinge."""

from __future__ import annotations

import numpy as np

from tempovla.expert.geometry import GRIP_CLOSE, GRIP_OPEN, unit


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
        z = float(np.mean(zs)) - 0.02
        r = 0.8 * length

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
        self.hold(4, gripper=GRIP_CLOSE)
        start = at(angle_now(), 0.06)
        self.move(np.array([start[0], start[1], hi[2] + 0.05]), tol=0.015, overshoot=True)
        self.move(start, tol=0.012, precise=True, max_steps=60)
        self.pause()
        lead = 0.3 * turn

        def done() -> bool:
            return abs(q_now() - q_goal) < 0.003 or self.holds(("open" if opening else "close", name))

        self._drive(lambda: at(angle_now() + lead, 0.0), done, scale=0.6, max_steps=160)
        t = at(angle_now(), 0.0) - at(angle_now() - 0.05 * turn, 0.0)
        self._retreat(-unit(t), 0.05, 0.08)
        self.gripper = GRIP_OPEN
