"""The skilled expert: the motion primitives of :class:`~tempovla.expert.primitives.Expert` with one skill per
kind of goal predicate (:func:`~tempovla.expert.planner.plan`), each skill in its own module.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tempovla.expert.geometry import unit
from tempovla.expert.planner import Step, plan, scene_things
from tempovla.expert.primitives import Expert
from tempovla.expert.skills.articulation import ArticulationSkill
from tempovla.expert.skills.door import DoorSkill
from tempovla.expert.skills.drawer import DrawerSkill
from tempovla.expert.skills.insert import InsertSkill
from tempovla.expert.skills.knob import KnobSkill
from tempovla.expert.skills.pick_place import PickPlaceSkill
from tempovla.expert.skills.push import PushSkill


class SkillExpert(PickPlaceSkill, InsertSkill, PushSkill, KnobSkill, DoorSkill, DrawerSkill, ArticulationSkill, Expert):
    """The :class:`~tempovla.expert.primitives.Expert` with the skills of :func:`plan` (drawers, doors, knobs, pushes,
    shared targets). ``run`` plans from the goal predicates and runs the steps."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.things = scene_things(self.env)
        #: an orientation to hold instead of the top-down one (a horizontal grasp of a drawer handle)
        self.orient: np.ndarray | None = None
        #: a pitch applied to the top-down orientation (a grasp at the far, low edge of the workspace)
        self.tilt: np.ndarray | None = None
        self._slot = (0, 1)
        #: the side of a rim-held object (a mug) to grip, a horizontal unit vector from its centre (None: the
        #: side toward the robot): the insert skill grips the trailing side, so that the cup leads the hand
        self.rim_side: np.ndarray | None = None
        #: the last pick gave up with the hand stopped on an open drawer's front (:meth:`stopped_over`)
        self._stopped_on_drawer = False

    # --------------------------------------------------------------------------------------------- plumbing
    def commanded_orientation(self, target_r: np.ndarray) -> np.ndarray:
        if self.orient is not None:
            return self.orient
        if self.tilt is not None:
            return self.tilt @ target_r
        return target_r

    def _tilt_toward(self, point: np.ndarray, angle: float) -> np.ndarray:
        """A world rotation that pitches the fingers ``angle`` rad away from the robot's base, toward ``point``: the
        wrist then trails the fingertips, which reach further and lower than an upright hand."""
        f = point - self.scene.pos("robot0_base")
        f[2] = 0.0
        a = unit(np.cross(np.array([0.0, 0.0, 1.0]), unit(f)))
        k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        t = -angle  # about z x f, a positive angle pitches the fingers back toward the base
        return np.eye(3) + np.sin(t) * k + (1.0 - np.cos(t)) * (k @ k)

    def holds(self, predicate: Sequence[str]) -> bool:
        """Whether a goal predicate holds now, by LIBERO's own predicate functions."""
        return bool(self.env.raw._eval_predicate(list(predicate)))

    def run(self, goal: list[list[str]]) -> None:
        """Plan the goal's steps and run them; a step that did not reach its predicate is tried once more."""
        steps = plan(goal, self.things)
        for step in steps:
            for _ in range(2):
                if self.env.check_success() or self.holds(step.predicate):
                    break
                self.do(step)
        # a released object may still be settling: wait a moment (recording stops once the goal has held
        # SUCCESS_HOLD steps past its first success)
        for _ in range(60):
            self.hold(1)

    def do(self, step: Step) -> None:
        kind = self.things[step.args[0]].kind
        if step.skill == "pick_place":
            self._slot = (step.slot, step.slots)
            try:
                self.pick_place(*step.args)
            finally:
                self._slot = (0, 1)
        elif step.skill == "push":
            self.push(*step.args)
        elif step.skill == "insert":
            self.insert(*step.args)
        elif step.skill in ("open", "close") and kind == "drawer":
            self.slide(step.args[0], opening=step.skill == "open")
        elif step.skill in ("open", "close"):
            self.swing(step.args[0], opening=step.skill == "open")
        else:
            self.turn(step.args[0], on=step.skill == "turnon")
