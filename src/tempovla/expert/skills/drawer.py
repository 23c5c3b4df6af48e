"""Opening and closing a drawer: grasp its handle, pull or push it along the slide joint."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tempovla.expert.geometry import GRIP_CLOSE, GRIP_OPEN, Grasp, unit
from tempovla.expert.skills.articulation import Articulation


@dataclass(frozen=True)
class DrawerTuning:
    """How the drawer skill pulls a drawer open by its handle and pushes it shut (m, rad, steps)."""

    stand_off: float = 0.11  # opening: the hand lines up this far in front of the handle
    over: float = 0.02  # and comes in this far over that point
    approach_tol: float = 0.015  # tolerance of the moves to above a start point
    stand_tol: float = 0.01  # tolerance of the move to the stand-off point
    stand_steps: int = 40  # its step budget
    into: float = 0.004  # the grasp point this far behind the handle's centre
    grip_tol: float = 0.006  # tolerance of the move onto the handle
    grip_steps: int = 80  # its step budget
    close_hold: tuple[int, int] = (8, 13)  # range of the steps the fingers are held closing on the handle
    pull_ahead: float = 0.03  # the pull aims this far ahead of the handle
    open_margin: float = 0.012  # the drawer counts as open this near its open end (past LIBERO's call)
    pull_speed: float = 0.6  # speed scale of the pull
    pull_steps: int = 120  # its step budget
    open_hold: tuple[int, int] = (5, 9)  # range of the steps the fingers are held opening after the pull
    back_out: float = 0.07  # the hand backs out this far, fingers still vertical
    rise: float = 0.06  # then rises this far, upright
    push_lean: float = 0.6  # rad: closing, the hand leans this far so that it trails the fingertips
    close_steps: int = 4  # steps the fingers are held closing before the push
    push_start: float = 0.045  # closing: the push starts this far in front of the handle
    push_over: float = 0.08  # the hand comes in this far over the push's start
    push_start_tol: float = 0.01  # tolerance of the move down to the push's start
    push_start_steps: int = 60  # its step budget
    push_ahead: float = 0.03  # the push aims this far ahead of the handle
    push_speed: float = 0.7  # speed scale of the push
    push_steps: int = 120  # its step budget
    push_back_out: float = 0.05  # after the push the hand backs out this far
    push_back_up: float = 0.05  # and rises this far


#: How the drawer skill slides.
DRAWER = DrawerTuning()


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
            # grasp with x up turns joint 7 far round, and the next top-down pick then winds it into its limit (the
            # hand stays well off top-down for the whole pick)
            x = np.array([0.0, 0.0, -1.0])
            grasp = Grasp(orient=np.column_stack([x, np.cross(inward, x), inward]))
            over = handle + out * DRAWER.stand_off + np.array([0.0, 0.0, DRAWER.over])
            self.move(over, tol=DRAWER.approach_tol, overshoot=True, grasp=grasp)
            self._align(grasp=grasp)
            stand = handle + out * DRAWER.stand_off
            self.move(stand, tol=DRAWER.stand_tol, precise=True, max_steps=DRAWER.stand_steps, grasp=grasp)
            self.pause()
            grip = handle + inward * DRAWER.into
            self.move(grip, tol=DRAWER.grip_tol, precise=True, max_steps=DRAWER.grip_steps, grasp=grasp)
            self.hold(int(self.rng.integers(*DRAWER.close_hold)), gripper=GRIP_CLOSE)
            # pull with the handle, a little ahead of it, until LIBERO calls the drawer open with some margin
            self._drive(
                lambda: self._handle(art, out) + out * DRAWER.pull_ahead,
                lambda: self.holds(("open", site)) and abs(self._q(art) - art.q_open) < DRAWER.open_margin,
                scale=DRAWER.pull_speed,
                max_steps=DRAWER.pull_steps,
                grasp=grasp,
            )
            self.hold(int(self.rng.integers(*DRAWER.open_hold)), gripper=GRIP_OPEN)
            self._retreat(out, DRAWER.back_out, 0.0, grasp=grasp)
            self._retreat(out, 0.0, DRAWER.rise)
        else:
            # fingers side by side across the push, the hand tilted so that it trails the fingertips: upright,
            # the forearm meets the cabinet's top edge before a low drawer is shut
            inward = -out
            x = np.array([-inward[1], inward[0], 0.0])
            z = unit(np.array([0.0, 0.0, -np.cos(DRAWER.push_lean)]) + inward * np.sin(DRAWER.push_lean))
            grasp = Grasp(orient=np.column_stack([x, np.cross(z, x), z]))
            self.hold(DRAWER.close_steps, gripper=GRIP_CLOSE)
            start = handle + out * DRAWER.push_start
            over = start + np.array([0.0, 0.0, DRAWER.push_over])
            self.move(over, tol=DRAWER.approach_tol, overshoot=True, grasp=grasp)
            self._align(grasp=grasp)
            self.move(start, tol=DRAWER.push_start_tol, precise=True, max_steps=DRAWER.push_start_steps, grasp=grasp)
            self.pause()
            # the drawer's damping resists: keep the hand a little ahead of the handle until it is shut
            self._drive(
                lambda: self._handle(art, out) - out * DRAWER.push_ahead,
                lambda: self.holds(("close", site)),
                scale=DRAWER.push_speed,
                max_steps=DRAWER.push_steps,
                grasp=grasp,
            )
            self._retreat(out, DRAWER.push_back_out, DRAWER.push_back_up, grasp=grasp)
            self.gripper = GRIP_OPEN
