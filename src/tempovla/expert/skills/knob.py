"""Turning a knob on or off: grasp it on its axis and turn the wrist about the joint."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tempovla.expert.geometry import GRIP_CLOSE, GRIP_OPEN, unit, yaw_for_axis


@dataclass(frozen=True)
class KnobTuning:
    """How the knob skill grips a knob, turns it and lets go (m, rad, steps)."""

    grip_drop: float = 0.012  # the knob is gripped this far under its top
    over: float = 0.07  # the hand comes in this far over the grasp point
    over_tol: float = 0.008  # tolerance of that move
    grip_tol: float = 0.006  # tolerance of the move down to the grasp point
    grip_steps: int = 60  # its step budget
    close_hold: tuple[int, int] = (8, 13)  # range of the steps the fingers are held closing
    on_angle: float = 1.1  # rad: turned on this far, past LIBERO's threshold (0.5 for the stove), short of the stop
    past: float = 0.1  # rad: the wrist turns this much past the knob's goal, so that the knob gets there
    align_steps: int = 50  # step budget of the wrist's turn
    align_tol: float = 0.05  # rad: tolerance of the wrist's turn
    open_hold: tuple[int, int] = (4, 8)  # range of the steps the fingers are held opening
    open_wait: int = 20  # the most steps waited for the fingers to open
    opened: float = 0.06  # fingers wider than this are open
    rise: float = 0.08  # the hand rises this far after letting go
    rise_tol: float = 0.015  # tolerance of that rise
    rise_steps: int = 40  # its step budget


#: How the knob skill turns.
KNOB = KnobTuning()


class KnobSkill:
    """Turning a knob on or off (a mixin of :class:`~tempovla.expert.skills.SkillExpert`)."""

    def turn(self, name: str, *, on: bool) -> None:
        """Grasp a knob on its axis and turn the wrist about the joint axis past LIBERO's on (off) threshold."""
        art = self.articulation(name)
        d = self.scene.d
        hi = self._body_box(art.body)[1]
        center = np.array(d.xpos[art.body])
        knob = self.env.sim.model.body_id2name(art.body)
        half, axes = self.scene.local_extent(knob)
        short = axes[:, int(np.argmin(half))]
        self.yaw = yaw_for_axis(unit(short[:2]))
        grip = np.array([center[0], center[1], hi[2] - KNOB.grip_drop])
        self.gripper = GRIP_OPEN
        self.move(grip + np.array([0.0, 0.0, KNOB.over]), tol=KNOB.over_tol, overshoot=True)
        self.pause()
        self.move(grip, tol=KNOB.grip_tol, precise=True, max_steps=KNOB.grip_steps)
        self.hold(int(self.rng.integers(*KNOB.close_hold)), gripper=GRIP_CLOSE)
        q_goal = min(art.q_open, KNOB.on_angle) if on else art.q_close
        sign = float(np.sign(q_goal - art.q)) * (float(np.sign(art.axis[2])) or 1.0)
        self.yaw += sign * (abs(q_goal - art.q) + KNOB.past)
        self._align(max_steps=KNOB.align_steps, tol=KNOB.align_tol)
        self.hold(int(self.rng.integers(*KNOB.open_hold)), gripper=GRIP_OPEN)
        for _ in range(KNOB.open_wait):
            if self.scene.gripper_width() > KNOB.opened:
                break
            self.hold(1)
        pos, _ = self.env.eef_pose()
        self.move(pos + np.array([0.0, 0.0, KNOB.rise]), tol=KNOB.rise_tol, max_steps=KNOB.rise_steps)
        self.yaw = 0.0
