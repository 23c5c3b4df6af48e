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

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from tempovla.sim.experts import (
    EMPTY_GRIP,
    FINGERTIP_DROP,
    GRIP_CLOSE,
    GRIP_OPEN,
    Expert,
    _yaw_for_axis,
    rotvec_of,
)

#: Predicate heads that have a skill, with their arity (arguments after the head).
SKILL_HEADS = {"in": 2, "on": 2, "open": 1, "close": 1, "turnon": 1, "turnoff": 1}
#: What a name in a goal can be (see :class:`Thing`).
KINDS = ("object", "fixture", "region", "drawer", "door", "knob")
#: Objects lower than this (m) and wider than :data:`OPEN_FINGERS` every way are pushed onto a table region rather
#: than grasped (a plate: 1.9 cm tall, 13.7 cm wide); a flat box that fits between the fingers (the chocolate
#: pudding: 2.7 cm tall, 4.6 cm across) is picked and placed.
FLAT_HEIGHT = 0.03
#: The widest object (m, its smallest horizontal extent) that fits between the open fingers.
OPEN_FINGERS = 0.075
#: The Panda hand's body around the grasp point (m, measured from its collision geometry): half its length along
#: the finger axis, half its width across it, and its underside above the grasp point (the fingertips reach 1.3 cm
#: below the grasp point, the hand's body starts 2.4 cm above it).
HAND_HALF_LENGTH, HAND_HALF_WIDTH, HAND_UNDERSIDE = 0.105, 0.035, 0.024
#: The open fingers around the grasp point (m): how far they reach out (4.5 cm to an open finger's outer face, plus
#: its half width), how far the fingertips hang below it, and how high an approach clears a neighbour's top.
FINGER_REACH, APPROACH_MARGIN = 0.05, 0.02  # FINGERTIP_DROP: experts.FINGERTIP_DROP
#: The hand and wrist above the grasp point (m): the room a hand needs under a fixture (a drawer's underside).
HAND_HEIGHT = 0.15
#: How high over the hand's underside (m) a fixture part counts as standing over a gripped object: the pick's
#: lift and the carry above it (a drawer's top stands up to 30 cm over the table).
OVERHANG_LIFT = 0.35
#: The longest slide (m) along the table that :func:`overhang_slide` proposes (a person drags a bowl a hand's width).
MAX_SLIDE = 0.12
#: A neighbour whose top is less than this (m) over the slid object's bottom does not block its slide: the flat
#: objects (:data:`FLAT_HEIGHT`: the cream cheese box lying flat, 1.8 cm, a plate) are met low on a bowl's sloped
#: wall and nudged aside. At 1 cm the cream cheese beside the bowl and the wine bottle behind it blocked every way
#: out from under the open drawer in 9 of libero_goal task 3's 17 failures on 150 placements (traced), the lift
#: then met the drawer and the bowl slipped out or the pick failed.
SLIDE_PAST = FLAT_HEIGHT
#: How far the fingers lean into a doorway (rad) when the insert skill carries an object through it.
INSERT_LEAN = 0.9
#: How high (m) over the region's bottom the carried object's bottom goes through the doorway. A cup gripped with
#: the fingers already leaning hangs upright (10.3 cm of the microwave's 14.4, whose floor stands 0.8 cm over the
#: region's bottom); at 4 cm, as the tilted cup was carried, an upright one's rim passes 0.9 cm under the top slab,
#: which the 10 degrees it swings in the grip take up. Measured on 12 placements: 1.8 cm 4 kept, 2.5 cm 10, 3.2 cm 8.
INSERT_CLEARANCE = 0.025
#: How far over the open door's top (m) the leaned hand rises, straight up, before it carries the object to the
#: doorway's mouth: leaned, the hand's far end hangs lower than the fingers' level and caught the door's top edge
#: (traced). Measured on seed 31's 50 placements: 0.04 kept 46, 0.07 kept 39.
INSERT_OVER_DOOR = 0.04
#: A push (a slide): how far behind the object's centre (m) the closed fingertips press down on it, how hard (the
#: downward action while sliding), at most how many slides, how near the region's centre (m) counts as there, and how
#: far (m) the hand may drift from the object's centre before the slide has lost it.
PUSH_BEHIND = 0.01
PUSH_PRESS = 0.15
PUSH_SLIDES = 3
PUSH_ARRIVED = 0.012
PUSH_LOST = 0.05
PUSH_SLIDE_STEPS = 200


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


def bddl_goal(bddl_file: str) -> list[list[str]]:
    """A task's goal predicates read from its BDDL file with LIBERO's own parser (no simulator built)."""
    from libero.libero.envs.bddl_utils import robosuite_parse_problem

    return [list(map(str, p)) for p in robosuite_parse_problem(bddl_file)["goal_state"]]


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
            flat = obj.height < FLAT_HEIGHT and obj.width > OPEN_FINGERS  # too low and too wide to grasp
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


# ------------------------------------------------------------------------------------------------------ the scene
def _joint_types(env: object, joints: Sequence[str] | None) -> list[int]:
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
    from tempovla.sim.experts import Scene

    raw = env.raw  # type: ignore[attr-defined]
    scene = Scene(env)  # type: ignore[arg-type]
    things: dict[str, Thing] = {}
    for name in raw.objects_dict:
        lo, hi = scene.box(name)
        width = 2.0 * float(scene.local_extent(name)[0].min())
        things[name] = Thing(name, "object", height=float(hi[2] - lo[2]), width=width)
    for name, fixture in raw.fixtures_dict.items():
        types = _joint_types(env, getattr(fixture, "joints", None))
        kind = "fixture"
        if HINGE in types and callable(getattr(fixture, "turn_on", None)):
            kind = "knob"
        elif HINGE in types and _implements(fixture, "is_open"):
            kind = "door"
        things[name] = Thing(name, kind)
    for name, site in raw.object_sites_dict.items():
        types = _joint_types(env, getattr(site, "joints", None))
        kind = "drawer" if types and all(t == SLIDE for t in types) else "region"
        things[name] = Thing(name, kind, parent=getattr(site, "parent_name", None))
    return things


def plan_for_env(env: object) -> list[Step]:
    """The plan of the env's task (raises :class:`UnsupportedGoal` naming a predicate no skill covers)."""
    from tempovla.sim.experts import goal_predicates

    return plan(goal_predicates(env), scene_things(env))  # type: ignore[arg-type]


def rim_side_clear_of_handle(side: np.ndarray, handle: np.ndarray) -> np.ndarray:
    """The rim side to grip (a horizontal unit vector from the cup's centre): ``side``, or, when the handle (the
    horizontal offset of the mug's box centre from its cup's centre) lies within 60 degrees of it, ``side`` turned
    70 degrees away from the handle. An offset under 5 mm is no handle."""
    u = _unit(np.asarray(side, dtype=np.float64)[:2])
    handle = np.asarray(handle, dtype=np.float64)[:2]
    if np.linalg.norm(handle) <= 0.005:
        return u
    h = _unit(handle)
    if float(u @ h) <= np.cos(np.radians(60.0)):
        return u
    turn = np.radians(70.0) * (1.0 if float(u[0] * h[1] - u[1] * h[0]) < 0 else -1.0)
    c, s = np.cos(turn), np.sin(turn)
    return np.array([c * u[0] - s * u[1], s * u[0] + c * u[1]])


def corners_xy(lo: np.ndarray, hi: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """The four horizontal corners (4, 2) of the box ``(lo, hi)``, relative to ``origin``'s x and y."""
    return np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])]) - np.asarray(origin)[:2]


def doorway_middle(
    boxes: Sequence[tuple[np.ndarray, np.ndarray]],
    p: np.ndarray,
    inward: np.ndarray,
    depths: tuple[float, float],
    z_lo: float,
    z_hi: float,
) -> float:
    """How far (m) to shift ``p`` across a doorway, along ``(-inward_y, inward_x)``, to the middle of what is free
    along the way in: between the nearest fixture boxes on either side of ``p`` that reach into the depths
    ``depths`` (along ``inward`` from ``p``; negative is toward the mouth) at heights between ``z_lo`` and
    ``z_hi``. A box across ``p`` itself (the floor, the top slab: outside those heights) does not count; 0 when
    either side has no box.

    The microwave's heating region is centred 4 cm off the middle of its inside (libero_10 task 9), and a cup aimed
    at the region's centre met the side wall's edge; along the way in, the open door's edge can stand nearer still."""
    across = np.array([-inward[1], inward[0]])
    left, right = -np.inf, np.inf
    for lo, hi in boxes:
        if hi[2] <= z_lo or lo[2] >= z_hi:
            continue
        corners = corners_xy(lo, hi, p)
        along, side = corners @ inward[:2], corners @ across
        if along.max() < depths[0] or along.min() > depths[1]:
            continue
        if side.min() >= 0.0:
            right = min(right, float(side.min()))
        elif side.max() <= 0.0:
            left = max(left, float(side.max()))
    if not (np.isfinite(left) and np.isfinite(right)):
        return 0.0
    return (left + right) / 2.0


def hand_clearance_shift(
    pt: np.ndarray, yaw: float, boxes: Sequence[tuple[np.ndarray, np.ndarray]], reach: float
) -> np.ndarray:
    """How far to move a flat object's grasp across the finger axis, along the object, so that the hand's body
    clears the tall neighbours it would come down on (a standing milk carton beside a cream cheese box lying flat;
    traced on libero_10 task 1: the hand stopped on the carton's top and knocked it over).

    The hand is 21 cm long along the finger axis and 7 cm across it, its underside 2.4 cm above the grasp point
    (:data:`HAND_HALF_LENGTH`, ...). A neighbour box ``(lo, hi)`` whose top is above that underside and which
    overlaps the footprint on one side of the grasp line is cleared by 5 mm; one that reaches across the grasp line
    (a basket the object lies by) cannot be cleared by a shift and is left; neighbours on both sides: no shift. The
    shift is at most ``reach - 1.5 cm`` (``reach``: how far the object extends across the fingers from the grasp),
    so the fingers stay on the object. Returns the world shift (3,)."""
    axis = np.array([-np.sin(yaw), np.cos(yaw)])  # the finger axis
    across = np.array([-axis[1], axis[0]])
    underside = float(pt[2]) + HAND_UNDERSIDE
    need = {1.0: 0.0, -1.0: 0.0}
    for lo, hi in boxes:
        if hi[2] < underside:
            continue  # lower than the hand's underside
        corners = corners_xy(lo, hi, pt)
        along, side = corners @ axis, corners @ across
        if along.max() < -HAND_HALF_LENGTH or along.min() > HAND_HALF_LENGTH:
            continue  # beyond the hand's ends
        if side.max() < -HAND_HALF_WIDTH or side.min() > HAND_HALF_WIDTH:
            continue  # clear of the hand already
        if side.min() < 0.0 < side.max():
            continue  # reaches across the grasp line: no shift clears it
        if side.min() >= 0.0:  # on the +across side: move the other way
            need[-1.0] = max(need[-1.0], HAND_HALF_WIDTH - float(side.min()) + 0.005)
        else:
            need[1.0] = max(need[1.0], HAND_HALF_WIDTH + float(side.max()) + 0.005)
    if need[1.0] > 0 and need[-1.0] > 0:
        return np.zeros(3)  # hemmed in on both sides: a shift would only trade one neighbour for the other
    sign = 1.0 if need[1.0] > 0 else -1.0
    shift = min(need[sign], max(reach - 0.015, 0.0))
    if shift <= 0:
        return np.zeros(3)
    return np.array([across[0] * shift * sign, across[1] * shift * sign, 0.0])


def approach_height(
    start: np.ndarray,
    hover: np.ndarray,
    boxes: Sequence[tuple[np.ndarray, np.ndarray]],
    ceilings: Sequence[tuple[np.ndarray, np.ndarray]] = (),
) -> float | None:
    """The height to come in at before going down to a grasp's ``hover`` point, when the straight line from the hand's
    ``start`` would sweep the open fingers through a neighbour standing beside the object (traced on libero_10 task 1:
    the hand came down diagonally from its start toward the cream cheese and knocked the milk carton over onto it;
    every later grasp closed on the carton).

    Along the straight path, the open fingers reach :data:`FINGER_REACH` from the hand's centre (either way: the wrist
    is still turning) and :data:`FINGERTIP_DROP` below it. A ``boxes`` box ``(lo, hi)`` that this footprint meets
    within 1 cm of its top is in the way. Returns the height that clears the tallest such box by
    :data:`APPROACH_MARGIN` (the hand then goes down vertically onto ``hover``), None when the path is clear, the
    hover point is already that high, or one of the ``ceilings`` (an open drawer over the object) leaves no room up
    there: its underside within :data:`HAND_HEIGHT` over that height and its footprint within the hand's half length
    of the hover point (libero_goal task 3: the bowl under the open top drawer, a wine bottle beside it)."""
    start, hover = np.asarray(start, dtype=np.float64), np.asarray(hover, dtype=np.float64)
    need = -np.inf
    for t in np.linspace(0.0, 1.0, 41):
        p = start + t * (hover - start)
        tip = p[2] - FINGERTIP_DROP
        for lo, hi in boxes:
            if hi[2] + 0.01 < tip:
                continue  # the fingertips pass over it
            gap = np.maximum(np.maximum(lo[:2] - p[:2], p[:2] - hi[:2]), 0.0)  # from the hand to the box's footprint
            if float(np.linalg.norm(gap)) < FINGER_REACH:
                need = max(need, float(hi[2]) + FINGERTIP_DROP + APPROACH_MARGIN)
    if need <= hover[2]:
        return None
    for lo, hi in ceilings:
        gap = np.maximum(np.maximum(lo[:2] - hover[:2], hover[:2] - hi[:2]), 0.0)
        if hover[2] < lo[2] < need + HAND_HEIGHT and float(np.linalg.norm(gap)) < HAND_HALF_LENGTH:
            return None
    return need


def _hand_frame(yaw: float) -> tuple[tuple[np.ndarray, float], tuple[np.ndarray, float]]:
    """The upright hand's footprint at ``yaw``: (unit axis, half extent) along the finger axis and across it."""
    axis = np.array([-np.sin(yaw), np.cos(yaw)])  # the finger axis
    return (axis, HAND_HALF_LENGTH), (np.array([-axis[1], axis[0]]), HAND_HALF_WIDTH)


def overhanging(
    pt: np.ndarray, yaw: float, overhangs: Sequence[tuple[np.ndarray, np.ndarray]], lift: float
) -> list[np.ndarray]:
    """The ``overhangs`` boxes ``(lo, hi)`` over an upright hand gripping at ``pt`` with ``yaw``: their underside
    less than ``lift`` m over the hand's underside, their footprint overlapping the hand's (:data:`HAND_HALF_LENGTH`
    along the finger axis, :data:`HAND_HALF_WIDTH` across); each as its four horizontal corners relative to ``pt``."""
    frame = _hand_frame(yaw)
    underside = float(pt[2]) + HAND_UNDERSIDE
    return [
        c
        for lo, hi in overhangs
        if underside < lo[2] < underside + lift
        for c in [corners_xy(lo, hi, pt)]
        if all((c @ u).max() > -h and (c @ u).min() < h for u, h in frame)
    ]


def overhang_slide(
    pt: np.ndarray,
    yaw: float,
    overhangs: Sequence[tuple[np.ndarray, np.ndarray]],
    held: tuple[np.ndarray, np.ndarray],
    neighbours: Sequence[tuple[np.ndarray, np.ndarray]],
    lift: float,
) -> np.ndarray | None:
    """How far to slide a just-gripped object along the table before lifting it, so that the hand's body rises clear
    of what stands over it (an open drawer above a bowl: libero_goal task 3, traced: the hand's body met the drawer's
    underside 10 cm up and the lift stopped there, the bowl still on the table).

    The hand's footprint (:data:`HAND_HALF_LENGTH` along the finger axis, :data:`HAND_HALF_WIDTH` across, around the
    grasp point ``pt`` at ``yaw``) must clear every ``overhangs`` box ``(lo, hi)`` that it lies under and whose
    underside the hand's underside meets within ``lift`` m. Tried: the four directions of the hand's axes, each the
    shortest travel that clears them all by 1 cm; a direction that needs more than :data:`MAX_SLIDE`, or drags the
    ``held`` object's box through a ``neighbours`` box whose top stands :data:`SLIDE_PAST` or more over its bottom,
    is out. Returns the shortest world shift (3,), zeros when nothing overhangs, None when every direction is
    blocked."""
    frame = _hand_frame(yaw)
    over = overhanging(pt, yaw, overhangs, lift)
    if not over:
        return np.zeros(3)
    olo, ohi = held

    def overlap(alo: np.ndarray, ahi: np.ndarray, blo: np.ndarray, bhi: np.ndarray) -> bool:
        return bool((np.minimum(ahi[:2], bhi[:2]) > np.maximum(alo[:2], blo[:2])).all())

    best: np.ndarray | None = None
    for u, h in frame:
        for d in (u, -u):
            # the hand's trailing end (h behind the grasp along d) must pass each box's far side along d
            travel = max(float((c @ d).max()) + h + 0.01 for c in over)
            if travel > MAX_SLIDE:
                continue
            shift = np.array([d[0] * travel, d[1] * travel, 0.0])
            # the box the held object sweeps on its way (its start and end boxes' hull)
            slo, shi = np.minimum(olo, olo + shift), np.maximum(ohi, ohi + shift)
            dragged_into = any(
                nhi[2] > olo[2] + SLIDE_PAST and overlap(slo, shi, nlo, nhi) and not overlap(olo, ohi, nlo, nhi)
                for nlo, nhi in neighbours
            )
            if not dragged_into and (best is None or travel < float(np.linalg.norm(best))):
                best = shift
    return best


# ------------------------------------------------------------------------------------------------------ the expert
@dataclass(frozen=True)
class Articulation:
    """One joint of a drawer, door or knob, as the skills see it (world frame, read when the skill starts)."""

    joint: str
    qpos_addr: int
    body: int
    axis: np.ndarray  # (3,) world joint axis
    anchor: np.ndarray  # (3,) world point on the axis
    q: float  # current position
    q_open: float  # the range end where LIBERO calls it open (or on)
    q_close: float  # the range end where LIBERO calls it closed (or off)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)


class SkillExpert(Expert):
    """The :class:`~tempovla.sim.experts.Expert` with the skills of :func:`plan` (drawers, doors, knobs, pushes,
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
        a = _unit(np.cross(np.array([0.0, 0.0, 1.0]), _unit(f)))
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

    def articulation(self, name: str) -> Articulation:
        """The joint of a drawer site or a door / knob fixture, with the range ends LIBERO calls open and closed."""
        raw, model = self.env.raw, self.env.sim.model
        owner = raw.object_sites_dict.get(name)
        fixture = raw.get_object(owner.parent_name) if owner is not None else raw.get_object(name)
        joints = getattr(owner if owner is not None else fixture, "joints", None) or []
        joints = [j for j in joints if _joint_types(self.env, [j])[0] in (SLIDE, HINGE)]
        joint = joints[0]
        jid = model.joint_name2id(joint)
        lo, hi = (float(x) for x in model.jnt_range[jid])
        addr = int(model.jnt_qposadr[jid])
        if callable(getattr(fixture, "turn_on", None)):
            q_open = hi if fixture.turn_on(hi) else lo
        else:
            q_open = lo if fixture.is_open(lo) else hi
        q_close = hi if q_open == lo else lo
        return Articulation(
            joint=joint,
            qpos_addr=addr,
            body=int(model.jnt_bodyid[jid]),
            axis=np.array(self.scene.d.xaxis[jid]),
            anchor=np.array(self.scene.d.xanchor[jid]),
            q=float(self.scene.d.qpos[addr]),
            q_open=q_open,
            q_close=q_close,
        )

    def _q(self, art: Articulation) -> float:
        return float(self.scene.d.qpos[art.qpos_addr])

    def _geoms(self, body: int) -> list[int]:
        m = self.scene.m
        return [
            g for g in range(m.ngeom) if int(m.geom_bodyid[g]) == body and (m.geom_contype[g] or m.geom_conaffinity[g])
        ]

    def _body_box(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        return self.scene.box(self.env.sim.model.body_id2name(body))

    def _drive(
        self,
        target: Callable[[], np.ndarray],
        done: Callable[[], bool],
        *,
        scale: float = 0.6,
        max_steps: int = 150,
        stall: int = 15,
    ) -> None:
        """Move toward a target that may move with the world (a door, a pushed object) until ``done`` holds, the
        budget is spent or nothing has moved for ``stall`` steps: a person pushing stops when it stops giving."""
        last, still = None, 0
        for k in range(max_steps):
            if done():
                return
            pos, _ = self.env.eef_pose()
            err = target() - pos
            dist = float(np.linalg.norm(err))
            if last is not None and float(np.linalg.norm(pos - last)) < 0.0015:
                still += 1
                if still > stall:
                    return
            else:
                still = 0
            last = pos
            mag = self.pace.speed(k, dist, scale=scale)
            noise = self.pace.trans_noise(mag) * 0.4
            rot = self._rot_cmd(self._down()) + self.pace.rot_noise(mag)
            self._act(np.concatenate([err / max(dist, 1e-9) * mag + noise, rot, [self.gripper]]))

    def _down(self) -> np.ndarray:
        from tempovla.sim.experts import R_DOWN, rot_z

        return rot_z(self.yaw) @ R_DOWN

    def _align(self, max_steps: int = 40, tol: float = 0.12) -> None:
        """Turn the hand in place until its orientation is within ``tol`` rad of the one asked for."""
        hold_at, _ = self.env.eef_pose()
        for _ in range(max_steps):
            pos, r = self.env.eef_pose()
            # what the commands turn to: checked against the untilted orientation, a top-down hand asked to lean
            # counted as aligned and returned without a step
            want = self.commanded_orientation(self._down())
            if float(np.linalg.norm(rotvec_of(want @ r.T))) < tol:
                return
            rot = self._rot_cmd(self._down())
            if not rot.any():
                rot = 0.35 * _unit(rotvec_of(want @ r.T))
            self._act(np.concatenate([np.clip((hold_at - pos) / 0.05, -0.3, 0.3), rot, [self.gripper]]))

    def _retreat(self, direction: np.ndarray, dist: float = 0.06, up: float = 0.05) -> None:
        pos, _ = self.env.eef_pose()
        self.move(pos + direction * dist + np.array([0.0, 0.0, up]), tol=0.015, max_steps=40)

    # -------------------------------------------------------------------------------------------- drawers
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
        return _unit(out)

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
            z = _unit(np.array([0.0, 0.0, -np.cos(0.6)]) + inward * np.sin(0.6))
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

    # ---------------------------------------------------------------------------------------------- doors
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
        self._retreat(-_unit(t), 0.05, 0.08)
        self.gripper = GRIP_OPEN

    # ---------------------------------------------------------------------------------------------- knobs
    def turn(self, name: str, *, on: bool) -> None:
        """Grasp a knob on its axis and turn the wrist about the joint axis past LIBERO's on (off) threshold."""
        art = self.articulation(name)
        d = self.scene.d
        hi = self._body_box(art.body)[1]
        center = np.array(d.xpos[art.body])
        knob = self.env.sim.model.body_id2name(art.body)
        half, axes = self.scene.local_extent(knob)
        short = axes[:, int(np.argmin(half))]
        self.yaw = _yaw_for_axis(_unit(short[:2]))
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

    # --------------------------------------------------------------------------------------------- pushing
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

        Pushed from behind instead, the fingers rode up a plate's sloped rim and over it, wedged under it and tipped
        it, or could not get down between it and the cabinet beside it (libero_goal task 5: testbed.md, *the plate
        slid, not pushed*). A slide whose hand drifts off the object ends, and the next goes down on it again."""
        goal = self.scene.site_pos(target)[:2]
        self.hold(4, gripper=GRIP_CLOSE)
        drop = self._finger_drop()
        for _ in range(PUSH_SLIDES):
            c = self._centre_xy(obj)
            if float(np.linalg.norm(goal - c)) < PUSH_ARRIVED:
                break
            way = _unit(goal - c)
            self.yaw = _yaw_for_axis(np.array([-way[1], way[0]]))  # both fingertips side by side across the way
            press = c - way * PUSH_BEHIND
            lo, hi = self.scene.box(obj)
            self.move(np.array([press[0], press[1], hi[2] + drop + 0.05]), tol=0.012, overshoot=True)
            # down to the table's height: the fingertips stop on the object and the move ends there
            self.move(np.array([press[0], press[1], lo[2] + drop]), tol=0.006, precise=True, max_steps=50)
            self._slide(obj, goal)
            self._retreat(np.zeros(3), 0.0, 0.05)
        self.gripper = GRIP_OPEN

    def _slide(self, obj: str, goal: np.ndarray) -> None:
        """Move the pressing hand toward ``goal`` until the object's centre is there or the hand has drifted off it."""
        for k in range(PUSH_SLIDE_STEPS):
            c = self._centre_xy(obj)
            err = goal - c
            dist = float(np.linalg.norm(err))
            pos, _ = self.env.eef_pose()
            if dist < PUSH_ARRIVED or float(np.linalg.norm(pos[:2] - c)) > PUSH_LOST:
                return
            mag = self.pace.speed(k, dist, scale=0.5)
            move = np.concatenate([err / max(dist, 1e-9) * mag, [-PUSH_PRESS]]) + self.pace.trans_noise(mag) * 0.4
            rot = self._rot_cmd(self._down()) + self.pace.rot_noise(mag)
            self._act(np.concatenate([move, rot, [self.gripper]]))

    def _centre_xy(self, obj: str) -> np.ndarray:
        lo, hi = self.scene.box(obj)
        return (lo[:2] + hi[:2]) / 2.0

    # ------------------------------------------------------------------------------------------ inserting
    def insert(self, obj: str, target: str) -> None:
        """Put an object into a region inside a fixture with a door (the microwave): gripped with the fingers
        leaning into the doorway, carried over the open door to the doorway's mouth, in low through the middle of
        the doorway, released on the floor as deep as the hand fits under the fixture's top, then pushed further
        in with the closed fingers."""
        sites = self.env.raw.object_sites_dict
        door = self.things[target].parent
        assert door is not None
        p = self.scene.site_pos(target)
        half = np.abs(np.asarray(self.env.sim.data.get_site_xmat(target)) @ np.asarray(sites[target].size))
        art = self.articulation(door)
        # the doorway is the region's face nearest the door's hinge (a door hangs at the edge of its doorway);
        # inward is the fixture's own horizontal axis through that face
        r = np.asarray(self.scene.d.xmat[self.scene.body_id(door)]).reshape(3, 3)

        def gap(a: np.ndarray) -> float:
            return abs(float((art.anchor - p)[:2] @ a[:2]) + float(half[:2] @ np.abs(a[:2])))

        inward = min((r[:, 0], -r[:, 0], r[:, 1], -r[:, 1]), key=gap).copy()
        inward[2] = 0.0
        inward = _unit(inward)
        extent = float(abs(half[:2] @ np.abs(inward[:2])))
        floor = float(p[2] - half[2])
        # an open door stands out from the fixture as high as the fixture: the hand's way to the object goes over
        # it (a straight path from where the hand is swept the door shut, and the object with it)
        door_top = float(self._body_box(art.body)[1][2])
        pos, _ = self.env.eef_pose()
        if pos[2] < door_top + 0.05:
            self.move(np.array([pos[0], pos[1], door_top + 0.05]), tol=0.015)
        # a rim-held object is gripped on its trailing side: the cup goes through the doorway ahead of the hand,
        # which meets the fixture's top slab a few centimetres before the doorway
        self.rim_side = -inward[:2]
        above = self.grasp_plan(obj)[0]
        self.move(np.array([above[0], above[1], max(door_top + 0.05, above[2] + 0.08)]), tol=0.015)
        # gripped with the fingers already leaning into the doorway, the cup hangs upright while the hand leans (the
        # finger pads' friction, 2.0, holds a pinch 52 degrees off the wall's normal). Gripped upright and leaned at
        # the mouth, the lean went into the cup: let go 41-61 degrees tilted, at its tipping angle, it fell back out
        # of the doorway (docs/testbed.md, *the mug gripped leaning*)
        self.tilt = self._tilt_toward(p + inward, INSERT_LEAN)
        try:
            try:
                picked = self.pick(obj)
            finally:
                self.rim_side = None
            if not picked:
                self.hold(6, gripper=GRIP_OPEN)
                self._retreat(np.zeros(3), 0.0, 0.06)
                return
            if self._carry_in(obj, target, door, p, inward, extent, floor, door_top):
                return
        finally:
            self.tilt = None
        self._retreat(-inward, 0.0, 0.06)
        self.gripper = GRIP_OPEN

    def _carry_in(
        self,
        obj: str,
        target: str,
        door: str,
        p: np.ndarray,
        inward: np.ndarray,
        extent: float,
        floor: float,
        door_top: float,
    ) -> bool:
        """Carry the held ``obj`` (the hand leaning) through the doorway of the fixture ``door`` onto the floor of
        ``target`` (centred at ``p``, ``extent`` deep from its doorway along ``inward``, its bottom at ``floor``), let
        it go and push it the rest of the way in. True when it was all the way in after the release (the hand has
        backed out)."""
        lo, hi = self.scene.box(obj)
        pos, _ = self.env.eef_pose()
        hang = max(pos[2] - lo[2], 0.0)
        size = float(abs((hi[:2] - lo[:2]) @ np.abs(inward[:2]))) / 2.0
        # the cup's own centre, not its box's (the handle pulls that aside), is what has to clear the walls
        grip_off = pos[:2] - self.scene.cup_centre(obj)
        z = floor + hang + INSERT_CLEARANCE
        way = (-(extent + size + 0.04), -extent + 0.02)  # from the mouth to just inside the doorway
        bottom = floor + INSERT_CLEARANCE
        shift = doorway_middle(self.scene.geom_boxes(door), p, inward, way, bottom, bottom + float(hi[2] - lo[2]))
        # the hand comes down at the mouth in front of the region's centre, and the cup goes in along the middle:
        # shifted before the mouth, the leaned hand's far end met the open door beside it (traced)
        mouth = p - inward * (extent + size + 0.04)
        hand_at_mouth = mouth[:2] + grip_off
        p = p + np.array([-inward[1], inward[0], 0.0]) * shift
        # the fingers lean into the doorway: the hand trails them and stays out from under the fixture's top
        lean = self._tilt_toward(p + inward, INSERT_LEAN)
        transit = max(z, pos[2], door_top + INSERT_OVER_DOOR)
        if pos[2] < transit - 0.01:
            # straight up over the open door first: on a way to the mouth that rose as it went over, the leaned
            # hand's far end met the door's top edge and the carry stalled (seed 31 attempt 47, traced)
            self.move(np.array([pos[0], pos[1], transit]), tol=0.012)
        self.move(np.array([*hand_at_mouth, transit]), tol=0.012, scale=0.7)
        self.tilt = lean
        at_mouth = np.array([*hand_at_mouth, z])
        self.move(at_mouth, tol=0.01, precise=True)
        self.pause()
        # coming down, the hand overshoots by up to 3 cm (traced): the cup's bottom then caught the floor's front edge
        self.move(at_mouth, tol=0.005, precise=True, max_steps=30)
        deep = p - inward * 0.01
        self.move(np.array([deep[0] + grip_off[0], deep[1] + grip_off[1], z]), tol=0.01, scale=0.5, max_steps=90)
        pos, _ = self.env.eef_pose()
        self.move(pos - np.array([0.0, 0.0, 0.02]), tol=0.006, precise=True, max_steps=20)
        self.hold(int(self.rng.integers(6, 10)), gripper=GRIP_OPEN)
        for _ in range(20):
            if self.scene.gripper_width() > 0.07:
                break
            self.hold(1)
        # the open inner finger stands in the cup, about its radius from the trailing wall: back off less than
        # that, lift it out, then back out (backing out at once, or closing the fingers there, drags the cup)
        self._retreat(-inward, 0.03, 0.0)
        self._retreat(np.zeros(3), 0.0, 0.06)
        self._retreat(-inward, 0.04, 0.0)
        if self.holds(("in", obj, target)) and self._inside(obj, p, inward, extent):
            self._retreat(-inward, 0.03, 0.06)
            return True
        # push it the rest of the way from behind, fingers closed and low
        lo, hi = self.scene.box(obj)
        c = (lo + hi) / 2.0
        self.hold(4, gripper=GRIP_CLOSE)
        back = np.array([c[0], c[1], lo[2] + 0.03 + self._finger_drop()]) - inward * (size + 0.03)
        pos, _ = self.env.eef_pose()
        self.move(np.array([back[0], back[1], max(pos[2], back[2])]), tol=0.012)
        self.move(back, tol=0.01, precise=True, max_steps=40)
        self._drive(
            lambda: self.env.eef_pose()[0] + inward * 0.05,
            lambda: self.holds(("in", obj, target)) and self._inside(obj, p, inward, extent),
            scale=0.4,
            max_steps=60,
        )
        self._retreat(-inward, 0.06, 0.0)
        return False

    def _inside(self, obj: str, p: np.ndarray, inward: np.ndarray, extent: float) -> bool:
        """Whether the whole object is past the doorway (LIBERO's ``in`` looks at its centre only, and a door
        closing on an object half in would push it back out)."""
        lo, hi = self.scene.box(obj)
        corners = corners_xy(lo, hi, p)
        return bool((corners @ inward[:2]).min() > -extent + 0.005)

    # ------------------------------------------------------------------------------------------- placing
    def pick_place(self, obj: str, target: str) -> None:
        """The base skill's pick (retried once) and place, with one more waypoint: straight up to the carry height
        when the target stands higher than the lift (a drawer's walls, the top of a cabinet), since the straight
        line from the lift to above the target would sweep the held object through the fixture's edge."""
        drawer_lean = None  # the retry's lean when the upright hand stopped on an open drawer's front
        for attempt in range(2):
            try:
                if self.pick(obj):
                    break
            finally:
                self.tilt = None
            pos, _ = self.env.eef_pose()
            pt = self.grasp_plan(obj)[0]
            on_drawer = self._stopped_on_drawer
            self._stopped_on_drawer = False
            self.hold(6, gripper=GRIP_OPEN)
            self.move(pos + np.array([0.0, 0.0, 0.06]), tol=0.015, max_steps=30)
            if attempt == 1:
                return
            if pos[2] > pt[2] + 0.02:
                # the hand stopped well above the grasp: the object lies beyond an upright hand's reach
                self.tilt = self._tilt_toward(pt, 0.5)
                drawer_lean = self.tilt if on_drawer else None
        carry = self.place_point(target, obj)[3]
        pos, _ = self.env.eef_pose()
        if carry > pos[2] + 0.02:
            # a weak grip (a bowl by its rim) creeps out of the fingers with every step it hangs: lift at the
            # pick's own pace; anything held firmly goes up gently
            scale = 0.8 if self.weak_grip else 0.4
            # a retry leaned because the upright hand stopped on an open drawer's front stays leaned up to the
            # carry height: straightened on the lift under the drawer, the loaded wrist's turn swung the hand 5 cm
            # aside and the lift stalled (libero_goal task 3, seed 61 attempt 24)
            self.tilt = drawer_lean
            try:
                self.move(np.array([pos[0], pos[1], carry]), tol=0.015, scale=scale, max_steps=100)
            finally:
                self.tilt = None
            if self.scene.gripper_width() < EMPTY_GRIP:
                # the object slipped out on the way up (a bowl by its rim, libero_goal task 3): carrying on would
                # aim the place from where it now lies, with an empty hand; a person opens and starts over, and the
                # plan's retry of this step picks it again
                self.hold(6, gripper=GRIP_OPEN)
                return
        self.place(obj, target)

    def grasp_plan(self, obj: str) -> tuple[np.ndarray, float, float]:
        """As the base skill, except that an object wider than the open fingers everywhere (a mug) is held by its
        rim, like a bowl, and that a grasp across the middle moves away from neighbours: along the finger axis
        from one an open finger would land on, and, for a flat object, across it from one the hand's body would
        come down on."""
        pt, yaw, up = super().grasp_plan(obj)
        half, axes = self.scene.local_extent(obj)
        lo, hi = self.scene.box(obj)
        center = (lo + hi) / 2.0
        middle = float(np.linalg.norm(pt[:2] - center[:2])) < 1e-6  # the base skill grips across the middle
        if middle and 2.0 * float(half.min()) > OPEN_FINGERS and hi[2] - lo[2] < 0.13:
            if self.rim_side is not None:
                pt, yaw = self._rim_grasp(obj, self.rim_side, float(half.min()), lo, hi)
                return pt, yaw, up
            radius = float(min(half.min(), (hi[0] - lo[0]) / 2.0))
            pt = np.array([center[0] - (radius - 0.017), center[1], hi[2] - 0.028])
            return pt, _yaw_for_axis(np.array([-1.0, 0.0])), up
        if middle:
            # the neighbours' boxes, read once for both shifts (this runs at every step of an approach)
            neighbours = self._neighbour_boxes(obj)
            pt = pt + self._clutter_shift(pt, yaw, neighbours)
            if hi[2] - lo[2] < FLAT_HEIGHT:  # gripped a centimetre over the table: the hand's body is low
                across = np.array([np.cos(yaw), np.sin(yaw)])  # across the finger axis (its sign does not count)
                reach = float(np.abs(axes[:2, :].T @ across) @ half)  # how far the object reaches that way
                pt = pt + hand_clearance_shift(pt, yaw, neighbours, reach)
        return pt, yaw, up

    def approach_height(self, obj: str, hover: np.ndarray) -> float | None:
        """Come in above a neighbour the straight way down to ``hover`` would sweep the fingers through
        (:func:`approach_height`)."""
        pos, _ = self.env.eef_pose()
        return approach_height(pos, hover, self._neighbour_boxes(obj), self._drawer_boxes())

    def _drawer_boxes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The boxes of the scene's drawers (what can stand over an object once it is open)."""
        bodies = {self.articulation(n).body for n, t in self.things.items() if t.kind == "drawer"}
        return [self._body_box(b) for b in bodies]

    def stopped_over(self, obj: str, hover: np.ndarray) -> bool:
        """An upright hand stopped 2 cm or more above its ``hover`` point with an open drawer over its footprint at
        the grasp has met the drawer's front on the way down (libero_goal task 3, traced: 6-7 cm up, on its front
        panel); going on down, it closed on nothing and lifted for 200 steps before the leaned retry. It gives up at
        once, and :meth:`pick_place`'s retry leans."""
        pos, _ = self.env.eef_pose()
        if self.tilt is not None or pos[2] < hover[2] + 0.02:
            return False
        pt, yaw, _ = self.grasp_plan(obj)
        self._stopped_on_drawer = bool(overhanging(pt, yaw, self._drawer_boxes(), HAND_HEIGHT))
        return self._stopped_on_drawer

    def lift_clearance(self, obj: str, pt: np.ndarray) -> np.ndarray:
        """Slide ``obj`` out from under an open drawer before lifting it (:func:`overhang_slide`); no slide when
        every direction is blocked (by a neighbour, or longer than :data:`MAX_SLIDE`)."""
        slide = overhang_slide(
            pt, self.yaw, self._drawer_boxes(), self.scene.box(obj), self._neighbour_boxes(obj), OVERHANG_LIFT
        )
        return np.zeros(3) if slide is None else slide

    def _neighbour_boxes(self, obj: str) -> list[tuple[np.ndarray, np.ndarray]]:
        """The boxes of the scene's objects other than ``obj``."""
        return [self.scene.box(o) for o in self.env.raw.objects_dict if o != obj]

    def _rim_grasp(
        self, obj: str, side: np.ndarray, radius: float, lo: np.ndarray, hi: np.ndarray
    ) -> tuple[np.ndarray, float]:
        """Grasp point and yaw on the rim of the cup at ``side`` of its centre (``lo``, ``hi``: the mug's box),
        fingers across the wall, turned away from the handle: the handle is where the box centre is pulled from the
        cup's centre; a side within 60 degrees of it is turned 70 degrees away (the fingers would close on it)."""
        centre = self.scene.cup_centre(obj)
        u = rim_side_clear_of_handle(side, (lo[:2] + hi[:2]) / 2.0 - centre)
        pt = centre + u * (radius - 0.017)
        return np.array([pt[0], pt[1], hi[2] - 0.028]), _yaw_for_axis(u)

    def _clutter_shift(
        self, pt: np.ndarray, yaw: float, neighbours: Sequence[tuple[np.ndarray, np.ndarray]]
    ) -> np.ndarray:
        """Shift a grasp along the finger axis, away from a neighbour (its box in ``neighbours``) that an open
        finger would land on (the cream cheese beside the milk): the fingers open 4 cm either side of the grasp,
        and closing still centres the object between them."""
        axis = np.array([-np.sin(yaw), np.cos(yaw)])  # R_DOWN's finger axis (world +y) turned by yaw
        side = np.array([-axis[1], axis[0]])
        reach = 0.045  # an open finger's outer face from the grasp point
        room = {}
        for sign in (1.0, -1.0):
            free = reach
            for olo, ohi in neighbours:
                if ohi[2] < pt[2] - 0.01:
                    continue  # below the fingers' height
                corners = corners_xy(olo, ohi, pt)
                along, across = corners @ axis * sign, corners @ side
                if across.max() < -0.012 or across.min() > 0.012 or along.max() < 0:
                    continue  # not in the finger's path
                free = min(free, max(float(along.min()), 0.0))
            room[sign] = free
        shift = float(np.clip((room[1.0] - room[-1.0]) / 2.0, -0.013, 0.013)) if min(room.values()) < reach else 0.0
        return np.array([axis[0] * shift, axis[1] * shift, 0.0])

    def place_point(self, target: str, obj: str) -> tuple[np.ndarray, float, float, float]:
        """As the base skill, plus: into a drawer, onto its floor, in the part that stands out of the cabinet and
        over its walls; several objects onto one target, each to its own spot."""
        release, surface, clearance, carry = super().place_point(target, obj)
        thing = self.things.get(target)
        sites = self.env.raw.object_sites_dict
        if thing is not None and thing.kind == "drawer":
            p = self.scene.site_pos(target)
            half = np.abs(np.asarray(self.env.sim.data.get_site_xmat(target)) @ np.asarray(sites[target].size))
            surface = float(p[2] - half[2] + 0.008)
            art = self.articulation(target)
            out = self._opening_dir(art)
            handle = self._handle(art, out)
            # the drawer's front wall is just inside the handle; the cabinet's front is where the wall is when shut
            wall = float(handle @ out) - 0.03
            front = wall - abs(art.q - art.q_close)
            shift = ((wall + front) / 2.0 - float(p @ out)) * out
            release = release + np.array([shift[0], shift[1], 0.0])
            top = self._body_box(art.body)[1][2]
            olo, _ = self.scene.box(obj)
            pos, _ = self.env.eef_pose()
            hang = max(pos[2] - olo[2], 0.0)
            release[2] = max(surface + hang + 0.015, clearance)
            carry = max(carry, top + hang + 0.03)
        k, n = self._slot
        if n > 1:
            release = release + self._slot_offset(target, obj, k, n)
        return release, surface, clearance, carry

    def _slot_offset(self, target: str, obj: str, k: int, n: int) -> np.ndarray:
        """Where the k-th of n objects sharing a target goes, relative to the target's centre: spread along the
        target's longer side, or its diagonal when it is square, as far apart as the objects are wide."""
        sites = self.env.raw.object_sites_dict
        if target in sites:
            half = np.abs(np.asarray(self.env.sim.data.get_site_xmat(target)) @ np.asarray(sites[target].size))[:2]
        else:
            lo, hi = self.scene.box(target)
            half = (hi[:2] - lo[:2]) / 2.0
        olo, ohi = self.scene.box(obj)
        width = float(np.min(ohi[:2] - olo[:2]))
        if abs(half[0] - half[1]) < 0.01:
            u = np.array([1.0, 1.0]) / np.sqrt(2.0)
        else:
            u = np.eye(2)[int(np.argmax(half))]
        spacing = width + 0.01
        along = (k - (n - 1) / 2.0) * spacing
        limit = float(np.min(half / np.maximum(np.abs(u), 1e-9))) - 0.01
        along = float(np.clip(along, -limit, limit))
        return np.array([u[0] * along, u[1] * along, 0.0])
