"""Skills beyond a single pick-and-place, planned from the task's BDDL goal predicates and the scene's geometry.

The plan is a pure function of the goal and of what each named thing *is* in the scene (:class:`Thing`, read from the
live environment by :func:`scene_things`), never of the task's name:

========================================  ==========================================================================
goal predicate                            plan
========================================  ==========================================================================
``open d`` / ``close d``, d a drawer       grasp the drawer's handle (the collision geom furthest out along the slide
region (a site on a slide joint)           joint), pull it along the joint; close: push the handle back in
``open f`` / ``close f``, f a door         push the door's free edge along its arc around the hinge
fixture (a hinge and ``is_open``)
``turnon k`` / ``turnoff k``, k a          grasp the knob on its axis and turn the wrist about the joint axis
fixture with ``turn_on`` (a hinge)
``in o r`` / ``on o r``                    pick-and-place (:meth:`SkillExpert.pick_place`); a region
                                           of a closed drawer is opened first; a flat object (under 3 cm) onto a
                                           table region is slid there, pressed on, instead; objects that share
                                           one target get distinct spots in it
========================================  ==========================================================================

A ``close`` goes after every step that puts something into what it closes (libero_10 lists "close the drawer" before
"put the bowl in it"). At run time a step whose predicate already holds is skipped (LIBERO's own predicate functions
decide), and a step that did not reach its predicate is tried once more. A goal with a predicate no skill covers is
refused before any attempt: :class:`UnsupportedGoal` names the predicate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from tempovla.expert.geometry import HAND, SHAPE

#: Predicate heads that have a skill, with their arity (arguments after the head).
SKILL_HEADS = {"in": 2, "on": 2, "open": 1, "close": 1, "turnon": 1, "turnoff": 1}
#: What a name in a goal can be (see :class:`Thing`).
KINDS = ("object", "fixture", "region", "drawer", "door", "knob")


class UnsupportedGoal(ValueError):
    """A goal predicate no expert skill covers (raised before any attempt, naming the predicate)."""


@dataclass(frozen=True)
class Thing:
    """What the planner needs to know about one name in a goal.

    Args:
        name: the BDDL name.
        kind: ``object`` (movable), ``fixture`` (static), ``region`` (a site: on the table when ``parent`` is None,
            else on / in ``parent``), ``drawer`` (a site on a slide joint: opens and closes, holds things), ``door``
            (a fixture with a hinge that opens and closes), ``knob`` (a fixture turned on by a hinge).
        parent: the object or fixture a site belongs to.
        height: vertical extent of an object's collision geometry (m), 0 for the others.
        width: an object's smallest horizontal extent (m, along its own axes), 0 for the others.
    """

    name: str
    kind: str
    parent: str | None = None
    height: float = 0.0
    width: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown kind {self.kind!r} for {self.name!r}; valid kinds: {', '.join(KINDS)}")


@dataclass(frozen=True)
class Step:
    """One skill call of a plan.

    Args:
        skill: ``pick_place``, ``push``, ``open``, ``close``, ``turnon`` or ``turnoff``.
        args: its arguments (names).
        predicate: the BDDL predicate the step makes true; the step is skipped when it already holds.
        slot: index of this object among those that share its target (``pick_place`` only).
        slots: how many objects share that target.
    """

    skill: str
    args: tuple[str, ...]
    predicate: tuple[str, ...]
    slot: int = 0
    slots: int = 1


def _text(pred: Sequence[str]) -> str:
    return "(" + " ".join(pred) + ")"


def check_heads(goal: Sequence[Sequence[str]]) -> None:
    """Refuse a goal whose predicates have no skill at all, from the predicates' names and arity alone.

    Raises:
        UnsupportedGoal: naming the first such predicate.
    """
    for pred in goal:
        head = str(pred[0]).lower() if pred else ""
        if SKILL_HEADS.get(head) != len(pred) - 1:
            raise UnsupportedGoal(
                f"no expert skill for the goal predicate {_text(pred)}; skills cover "
                + ", ".join(f"{h} ({n} argument{'s' if n > 1 else ''})" for h, n in SKILL_HEADS.items())
            )


def container_of(target: Thing, things: dict[str, Thing]) -> str | None:
    """The drawer or door that must be open for something to go into ``target`` (None when nothing closes it)."""
    if target.kind == "drawer":
        return target.name
    if target.kind == "region" and target.parent is not None:
        parent = things.get(target.parent)
        if parent is not None and parent.kind == "door":
            return parent.name
    return None


def plan(goal: Sequence[Sequence[str]], things: dict[str, Thing]) -> list[Step]:
    """The skill steps for a goal (a list of BDDL predicates), in execution order.

    Args:
        goal: the predicates, e.g. ``[["close", "white_cabinet_1_bottom_region"], ["in", "bowl_1", ...]]``.
        things: what each name is (:func:`scene_things`).

    Raises:
        UnsupportedGoal: for a predicate no skill covers, naming it (and why).
    """
    check_heads(goal)

    def thing(name: str, pred: Sequence[str]) -> Thing:
        if name not in things:
            raise UnsupportedGoal(f"goal predicate {_text(pred)} names {name!r}, which is not in the scene")
        return things[name]

    def refuse(pred: Sequence[str], what: Thing, wanted: str) -> UnsupportedGoal:
        return UnsupportedGoal(
            f"no expert skill for the goal predicate {_text(pred)}: {what.name!r} is a {what.kind}, the skill "
            f"needs {wanted}"
        )

    steps: list[Step] = []
    for pred in goal:
        head, args = str(pred[0]).lower(), tuple(str(a) for a in pred[1:])
        key = (head, *args)
        if head in ("in", "on"):
            obj, target = thing(args[0], pred), thing(args[1], pred)
            if obj.kind != "object":
                raise refuse(pred, obj, "a movable object")
            if target.kind not in ("object", "fixture", "region", "drawer"):
                raise refuse(pred, target, "an object, a fixture, a region or a drawer to put it on or in")
            box = container_of(target, things)
            if box is not None:
                steps.append(Step("open", (box,), ("open", box)))
            flat = obj.height < SHAPE.flat_height and obj.width > HAND.open_fingers  # too low and too wide to grasp
            flat_onto_table = flat and target.kind == "region" and target.parent is None
            skill = "push" if flat_onto_table else "insert" if box is not None and box != target.name else "pick_place"
            steps.append(Step(skill, (obj.name, target.name), key))
        elif head in ("open", "close"):
            what = thing(args[0], pred)
            if what.kind not in ("drawer", "door"):
                raise refuse(pred, what, "a drawer or a door")
            steps.append(Step(head, (what.name,), key))
        else:  # turnon / turnoff
            what = thing(args[0], pred)
            if what.kind != "knob":
                raise refuse(pred, what, "a knob (a fixture with a turn-on hinge)")
            steps.append(Step(head, (what.name,), key))
    steps = _dedupe(steps)
    steps = _close_last(steps, things)
    return _assign_slots(steps)


def _dedupe(steps: list[Step]) -> list[Step]:
    seen: set[tuple[str, ...]] = set()
    out = []
    for s in steps:
        if (s.skill, *s.args) not in seen:
            seen.add((s.skill, *s.args))
            out.append(s)
    return out


def _close_last(steps: list[Step], things: dict[str, Thing]) -> list[Step]:
    """Move each ``close X`` after the last step that puts something into X (nothing goes in once X is shut)."""
    out = list(steps)
    for s in [s for s in steps if s.skill == "close"]:
        i = out.index(s)
        out.pop(i)
        fills = [
            k
            for k, t in enumerate(out)
            if t.skill in ("pick_place", "push", "insert") and container_of(things[t.args[1]], things) == s.args[0]
        ]
        out.insert(max(i, fills[-1] + 1) if fills else i, s)
    return out


def _assign_slots(steps: list[Step]) -> list[Step]:
    """Objects put onto one target get slots 0..n-1, so the second is not dropped onto the first."""
    counts: dict[str, int] = {}
    for s in steps:
        if s.skill == "pick_place":
            counts[s.args[1]] = counts.get(s.args[1], 0) + 1
    seen: dict[str, int] = {}
    out = []
    for s in steps:
        if s.skill == "pick_place" and counts[s.args[1]] > 1:
            k = seen.get(s.args[1], 0)
            seen[s.args[1]] = k + 1
            s = Step(s.skill, s.args, s.predicate, slot=k, slots=counts[s.args[1]])
        out.append(s)
    return out


def joint_types(env: object, joints: Sequence[str] | None) -> list[int]:
    model = env.sim.model  # type: ignore[attr-defined]
    return [int(model.jnt_type[model.joint_name2id(j)]) for j in joints or []]


def _implements(obj: object, method: str) -> bool:
    fn = getattr(obj, method, None)
    if not callable(fn):
        return False
    try:
        fn(0.0)
    except NotImplementedError:
        return False
    return True


SLIDE, HINGE = 2, 3  # MuJoCo's mjJNT_SLIDE, mjJNT_HINGE


def scene_things(env: object) -> dict[str, Thing]:
    """What every object, fixture and site of a live LIBERO scene is, for :func:`plan`.

    A site on slide joints is a drawer; a fixture with a hinge is a knob when it has LIBERO's ``turn_on`` and a door
    when it implements ``is_open``; an object's height and width come from its collision geometry.
    """
    from tempovla.expert.scene import Scene

    raw = env.raw  # type: ignore[attr-defined]
    scene = Scene(env)  # type: ignore[arg-type]
    things: dict[str, Thing] = {}
    for name in raw.objects_dict:
        lo, hi = scene.box(name)
        width = 2.0 * float(scene.local_extent(name)[0].min())
        things[name] = Thing(name, "object", height=float(hi[2] - lo[2]), width=width)
    for name, fixture in raw.fixtures_dict.items():
        types = joint_types(env, getattr(fixture, "joints", None))
        kind = "fixture"
        if HINGE in types and callable(getattr(fixture, "turn_on", None)):
            kind = "knob"
        elif HINGE in types and _implements(fixture, "is_open"):
            kind = "door"
        things[name] = Thing(name, kind)
    for name, site in raw.object_sites_dict.items():
        types = joint_types(env, getattr(site, "joints", None))
        kind = "drawer" if types and all(t == SLIDE for t in types) else "region"
        things[name] = Thing(name, kind, parent=getattr(site, "parent_name", None))
    return things


def plan_for_env(env: object) -> list[Step]:
    """The plan of the env's task (raises :class:`UnsupportedGoal` naming a predicate no skill covers)."""
    from tempovla.expert.scene import goal_predicates

    return plan(goal_predicates(env), scene_things(env))  # type: ignore[arg-type]
