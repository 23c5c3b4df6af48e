"""Opening and closing a drawer: grasp its handle, pull or push it along the slide joint."""

from __future__ import annotations

import numpy as np

from tempovla.expert.geometry import GRIP_CLOSE, GRIP_OPEN, unit
from tempovla.expert.skills.articulation import Articulation


class DrawerSkill:
    """Opening and closing a drawer (a mixin of :class:`~tempovla.expert.skills.SkillExpert`)."""

    def _handle(self, art: Articulation, out: np.ndarray) -> np.ndarray:
        """The handle of a drawer: its collision geom furthest out along the opening direction."""
        geoms = self._geoms(art.body)
        d = self.scene.d
        g = max(geoms, key=lambda g: float(d.geom_xpos[g] @ out))
        return np.array(d.geom_xpos[g])

    def _opening_dir(self, art: Articulation) -> np.ndarray:
        """World direction the drawer's front moves when it opens (horizontal)."""
        out = art.axis * np.sign(art.q_open - art.q_close)
        out[2] = 0.0
        return unit(out)

    def slide(self, site: str, *, opening: bool) -> None:
        """Open a drawer (grasp the handle from the front, fingers above and below it, pull along the slide) or
        close it (from above, push the handle back in with the closed fingers)."""
        art = self.articulation(site)
        out = self._opening_dir(art)
        handle = self._handle(art, out)
        if opening:
            self.gripper = GRIP_OPEN
            inward = -out
            # the hand points into the drawer, fingers vertical: the bar is gripped from above and below, and the
            # handles of the drawers above and below stay clear of the fingers. Its x axis points down: the same
            # grasp with x up turns joint 7 from 0.79 to about -2, and the next top-down pick then winds it into its
            # limit (-2.9; the hand stayed 1.2-1.5 rad off top-down for the whole pick, libero_goal task 3, traced)
            x = np.array([0.0, 0.0, -1.0])
            self.orient = np.column_stack([x, np.cross(inward, x), inward])
            try:
                self.move(handle + out * 0.11 + np.array([0.0, 0.0, 0.02]), tol=0.015, overshoot=True)
                self._align()
                self.move(handle + out * 0.11, tol=0.01, precise=True, max_steps=40)
                self.pause()
                self.move(handle + inward * 0.004, tol=0.006, precise=True, max_steps=80)
                self.hold(int(self.rng.integers(8, 13)), gripper=GRIP_CLOSE)
                # pull with the handle, a little ahead of it, until LIBERO calls the drawer open with some margin
                self._drive(
                    lambda: self._handle(art, out) + out * 0.03,
                    lambda: self.holds(("open", site)) and abs(self._q(art) - art.q_open) < 0.012,
                    scale=0.6,
                    max_steps=120,
                )
                self.hold(int(self.rng.integers(5, 9)), gripper=GRIP_OPEN)
                self._retreat(out, 0.07, 0.0)
            finally:
                self.orient = None
            self._retreat(out, 0.0, 0.06)
        else:
            # fingers side by side across the push, the hand tilted so that it trails the fingertips: upright,
            # the forearm meets the cabinet's top edge before a low drawer is shut
            inward = -out
            x = np.array([-inward[1], inward[0], 0.0])
            z = unit(np.array([0.0, 0.0, -np.cos(0.6)]) + inward * np.sin(0.6))
            self.orient = np.column_stack([x, np.cross(z, x), z])
            self.hold(4, gripper=GRIP_CLOSE)
            start = handle + out * 0.045
            try:
                self.move(start + np.array([0.0, 0.0, 0.08]), tol=0.015, overshoot=True)
                self._align()
                self.move(start, tol=0.01, precise=True, max_steps=60)
                self.pause()
                # the drawer's damping resists: keep the hand a little ahead of the handle until it is shut
                self._drive(
                    lambda: self._handle(art, out) - out * 0.03,
                    lambda: self.holds(("close", site)),
                    scale=0.7,
                    max_steps=120,
                )
                self._retreat(out, 0.05, 0.05)
            finally:
                self.orient = None
            self.gripper = GRIP_OPEN
