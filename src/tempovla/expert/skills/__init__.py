"""The skilled expert: the motion primitives of :class:`~tempovla.expert.primitives.Expert` with one skill per
kind of goal predicate (:func:`~tempovla.expert.planner.plan`), each skill in its own module.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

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


@dataclass(frozen=True)
class RunTuning:
    """How :meth:`SkillExpert.run` goes through a plan."""

    step_tries: int = 2  # a step that did not reach its predicate is tried once more
    settle_steps: int = 60  # steps held still after the plan, while a released object settles


#: How the skills' expert runs a plan.
RUN = RunTuning()


class SkillExpert(PickPlaceSkill, InsertSkill, PushSkill, KnobSkill, DoorSkill, DrawerSkill, ArticulationSkill, Expert):
    """The :class:`~tempovla.expert.primitives.Expert` with the skills of :func:`plan` (drawers, doors, knobs, pushes,
    shared targets). ``run`` plans from the goal predicates and runs the steps."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.things = scene_things(self.env)

    # --------------------------------------------------------------------------------------------- plumbing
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
            for _ in range(RUN.step_tries):
                if self.env.check_success() or self.holds(step.predicate):
                    break
                self.do(step)
        # a released object may still be settling: wait a moment (recording stops once the goal has held
        # SUCCESS_HOLD steps past its first success)
        for _ in range(RUN.settle_steps):
            self.hold(1)

    def do(self, step: Step) -> None:
        kind = self.things[step.args[0]].kind
        if step.skill == "pick_place":
            self.pick_place(*step.args, slot=(step.slot, step.slots))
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
