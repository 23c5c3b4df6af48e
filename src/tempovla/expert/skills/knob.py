"""Turning a knob on or off: grasp it on its axis and turn the wrist about the joint."""

from __future__ import annotations

import numpy as np

from tempovla.expert.geometry import GRIP_CLOSE, GRIP_OPEN, unit, yaw_for_axis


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
        grip = np.array([center[0], center[1], hi[2] - 0.012])
        self.gripper = GRIP_OPEN
        self.move(grip + np.array([0.0, 0.0, 0.07]), tol=0.008, overshoot=True)
        self.pause()
        self.move(grip, tol=0.006, precise=True, max_steps=60)
        self.hold(int(self.rng.integers(8, 13)), gripper=GRIP_CLOSE)
        # on: about 0.6 rad past LIBERO's threshold (0.5 rad for the stove), not all the way to the end stop
        q_goal = min(art.q_open, 1.1) if on else art.q_close
        sign = float(np.sign(q_goal - art.q)) * (float(np.sign(art.axis[2])) or 1.0)
        self.yaw += sign * (abs(q_goal - art.q) + 0.1)
        self._align(max_steps=50, tol=0.05)
        self.hold(int(self.rng.integers(4, 8)), gripper=GRIP_OPEN)
        for _ in range(20):
            if self.scene.gripper_width() > 0.06:
                break
            self.hold(1)
        pos, _ = self.env.eef_pose()
        self.move(pos + np.array([0.0, 0.0, 0.08]), tol=0.015, max_steps=40)
        self.yaw = 0.0
