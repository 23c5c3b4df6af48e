"""The hand and the pure geometry the skills plan with: gripper orientations, the Panda hand's size, footprints,
doorways and clearances. Numpy only: every function here is a function of boxes and poses, testable without a
simulator.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: The default top-down gripper orientation (world frame): gripper x-axis (the finger closing axis) along world +y,
#: z-axis pointing down. LIBERO's robot starts in (almost) this orientation.
R_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
GRIP_OPEN, GRIP_CLOSE = -1.0, 1.0


@dataclass(frozen=True)
class HandSize:
    """The Panda hand around its grasp point (the end-effector site), in metres, from its collision geometry."""

    half_length: float = 0.105  # half the hand body's length along the finger axis: its footprint over a grasp
    half_width: float = 0.035  # half the hand body's width across the finger axis: its footprint over a grasp
    underside: float = 0.024  # the hand body's underside over the grasp point (at its sides it reaches below the palm)
    palm: float = 0.031  # the palm's underside, between the fingers, over the grasp point: the room for a neck's top
    fingertip_drop: float = 0.013  # how far the open fingertips hang under the grasp point
    finger_reach: float = 0.05  # how far the open fingers reach out from the grasp point (outer face, half width)
    open_gap: float = 0.075  # the open fingers' clear gap, less some aim: a body wider across is not gripped about
    open_fingers: float = 0.075  # the widest object (its smallest horizontal extent) that fits between open fingers
    height: float = 0.15  # the hand and wrist over the grasp point: the room a hand needs under a fixture


#: The Panda hand's size.
HAND = HandSize()


@dataclass(frozen=True)
class GripTuning:
    """What the fingers' opening (m) after a close says about the grasp."""

    weak: float = 0.02  # under this a thin wall (a rim) is squeezed weakly and creeps out: carry it without pauses
    empty: float = 0.003  # at or under this the fingers closed on nothing (fully closed reads about 0.001)


#: How the skills read a grasp from the fingers' opening.
GRIP = GripTuning()


@dataclass(frozen=True)
class ShapeTuning:
    """How the skills tell the kind of grasp an object needs from its collision boxes (m)."""

    tall: float = 0.1  # taller: a bottle or carton, gripped by the neck near the top (it tips easily)
    neck_width: float = 0.03  # narrower, of what reaches into the palm: a bottle's neck
    knob_rise: float = 0.012  # a knob stands at least this far over the rest of an object's top
    flat_height: float = 0.03  # lower, and wider than the open fingers every way: pushed onto a region, not grasped


#: How the skills classify an object's shape.
SHAPE = ShapeTuning()


@dataclass(frozen=True)
class ClearanceTuning:
    """The room the hand keeps from what stands beside and over a grasp (m unless stated)."""

    approach_margin: float = 0.02  # how high an approach from above clears a neighbour's top
    approach_band: float = 0.01  # a neighbour whose top is within this under the fingertips is in an approach's way
    approach_samples: int = 41  # points checked along the straight approach path
    body_margin: float = 0.005  # how far a grasp shifted for the hand's body clears the neighbour
    fingers_on_object: float = 0.015  # how much of the object stays between the fingers after that shift
    overhang_lift: float = 0.35  # how high over the hand's underside a fixture part stands over a grasp (lift, carry)
    max_slide: float = 0.12  # the longest slide along the table out from under a fixture (a hand's width)
    slide_margin: float = 0.01  # how far the slid hand's trailing end clears the fixture's far side
    slide_past: float = 0.03  # a neighbour lower than this over the slid object's bottom is nudged aside (flat_height)
    handle_offset: float = 0.005  # a mug's box centre off its cup's centre by less than this: no handle
    handle_cone: float = 60.0  # degrees: a rim side this near the handle is turned away from it
    handle_turn: float = 70.0  # degrees: how far that rim side is turned away


#: The clearances the grasp geometry keeps.
CLEARANCE = ClearanceTuning()


@dataclass(frozen=True, eq=False)
class Grasp:
    """The hand's variant for a pick or a move: the orientation its rotation commands turn to, and the side of a
    rim-held object to grip. The default (:data:`UPRIGHT`) is the top-down hand, gripping a rim toward the robot."""

    orient: np.ndarray | None = None  # an orientation held instead of the top-down one (a drawer handle's grip)
    tilt: np.ndarray | None = None  # a world rotation applied to the top-down orientation (a lean into a doorway)
    #: the side of a rim-held object to grip (a horizontal unit vector from its centre)
    rim_side: np.ndarray | None = None

    def orientation(self, target_r: np.ndarray) -> np.ndarray:
        """The orientation the rotation commands turn to when asked for ``target_r``."""
        if self.orient is not None:
            return self.orient
        if self.tilt is not None:
            return self.tilt @ target_r
        return target_r


#: The upright, top-down hand.
UPRIGHT = Grasp()


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotvec_of(r: np.ndarray) -> np.ndarray:
    """Axis-angle vector of a rotation matrix (log map), robust near 0 and pi."""
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    if angle < 1e-8:
        return np.zeros(3)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if angle > np.pi - 1e-4:
        # near pi the antisymmetric part vanishes; take the axis from the symmetric part instead
        axis = np.sqrt(np.clip((np.diag(r) + 1.0) / 2.0, 0.0, None))
        axis *= np.sign(w + (w == 0))
        return axis / np.linalg.norm(axis) * angle
    return w / (2.0 * np.sin(angle)) * angle


def top_knob(
    boxes: list[tuple[np.ndarray, np.ndarray]], *, rise: float = SHAPE.knob_rise, max_width: float = SHAPE.neck_width
) -> tuple[np.ndarray, float] | None:
    """A knob on an object's top, from its collision geoms' world boxes ``(lo, hi)``: the horizontal centre of what
    stands at least ``rise`` above the rest of the top, if that is narrower than ``max_width``, and the height of the
    rest's top. None for a flat top, a single box, or a wide upper part (a carton's gable, a bottle's shoulders)."""
    if len(boxes) < 2:
        return None
    top = max(float(b[1][2]) for b in boxes)
    upper = [b for b in boxes if float(b[1][2]) > top - rise]
    rest = [float(b[1][2]) for b in boxes if float(b[1][2]) <= top - rise]
    if not rest:
        return None
    lo, hi = np.min([b[0] for b in upper], axis=0), np.max([b[1] for b in upper], axis=0)
    if float(np.max(hi[:2] - lo[:2])) >= max_width:
        return None
    return (lo[:2] + hi[:2]) / 2.0, max(rest)


def yaw_for_axis(axis_xy: np.ndarray) -> float:
    """Gripper yaw (about world z, relative to :data:`R_DOWN`) that aligns the finger axis with ``axis_xy``."""
    # R_DOWN's finger axis is world +y: yaw rotates it to (-sin, cos)
    yaw = float(np.arctan2(-axis_xy[0], axis_xy[1]))
    # the grip is symmetric under a half turn: pick the smaller rotation
    if yaw > np.pi / 2:
        yaw -= np.pi
    elif yaw < -np.pi / 2:
        yaw += np.pi
    return yaw


def rim_side_clear_of_handle(side: np.ndarray, handle: np.ndarray) -> np.ndarray:
    """The rim side to grip (a horizontal unit vector from the cup's centre): ``side``, or, when the handle (the
    horizontal offset of the mug's box centre from its cup's centre) lies within 60 degrees of it, ``side`` turned
    70 degrees away from the handle. An offset under 5 mm is no handle."""
    u = unit(np.asarray(side, dtype=np.float64)[:2])
    handle = np.asarray(handle, dtype=np.float64)[:2]
    if np.linalg.norm(handle) <= CLEARANCE.handle_offset:
        return u
    h = unit(handle)
    if float(u @ h) <= np.cos(np.radians(CLEARANCE.handle_cone)):
        return u
    turn = np.radians(CLEARANCE.handle_turn) * (1.0 if float(u[0] * h[1] - u[1] * h[0]) < 0 else -1.0)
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

    A region need not be centred in its doorway (the microwave's heating region is not): aimed along the middle of
    what is free, a carried object clears the side wall's edge and the open door's edge beside the way in."""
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
    clears the tall neighbours it would come down on (a standing milk carton beside a cream cheese box lying flat:
    the hand would stop on the carton's top and knock it over).

    The hand is 21 cm long along the finger axis and 7 cm across it, its underside 2.4 cm above the grasp point
    (:data:`HAND`). A neighbour box ``(lo, hi)`` whose top is above that underside and which
    overlaps the footprint on one side of the grasp line is cleared by 5 mm; one that reaches across the grasp line
    (a basket the object lies by) cannot be cleared by a shift and is left; neighbours on both sides: no shift. The
    shift is at most ``reach - 1.5 cm`` (``reach``: how far the object extends across the fingers from the grasp),
    so the fingers stay on the object. Returns the world shift (3,)."""
    axis = np.array([-np.sin(yaw), np.cos(yaw)])  # the finger axis
    across = np.array([-axis[1], axis[0]])
    underside = float(pt[2]) + HAND.underside
    need = {1.0: 0.0, -1.0: 0.0}
    for lo, hi in boxes:
        if hi[2] < underside:
            continue  # lower than the hand's underside
        corners = corners_xy(lo, hi, pt)
        along, side = corners @ axis, corners @ across
        if along.max() < -HAND.half_length or along.min() > HAND.half_length:
            continue  # beyond the hand's ends
        if side.max() < -HAND.half_width or side.min() > HAND.half_width:
            continue  # clear of the hand already
        if side.min() < 0.0 < side.max():
            continue  # reaches across the grasp line: no shift clears it
        if side.min() >= 0.0:  # on the +across side: move the other way
            need[-1.0] = max(need[-1.0], HAND.half_width - float(side.min()) + CLEARANCE.body_margin)
        else:
            need[1.0] = max(need[1.0], HAND.half_width + float(side.max()) + CLEARANCE.body_margin)
    if need[1.0] > 0 and need[-1.0] > 0:
        return np.zeros(3)  # hemmed in on both sides: a shift would only trade one neighbour for the other
    sign = 1.0 if need[1.0] > 0 else -1.0
    shift = min(need[sign], max(reach - CLEARANCE.fingers_on_object, 0.0))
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
    ``start`` would sweep the open fingers through a neighbour standing beside the object (a hand coming down
    diagonally toward the cream cheese knocks the milk carton beside it over onto it).

    Along the straight path, the open fingers reach ``HAND.finger_reach`` from the hand's centre (either way: the wrist
    is still turning) and ``HAND.fingertip_drop`` below it. A ``boxes`` box ``(lo, hi)`` that this footprint meets
    within ``CLEARANCE.approach_band`` of its top is in the way. Returns the height that clears the tallest such box by
    ``CLEARANCE.approach_margin`` (the hand then goes down vertically onto ``hover``), None when the path is clear, the
    hover point is already that high, or one of the ``ceilings`` (an open drawer over the object) leaves no room up
    there: its underside within ``HAND.height`` over that height and its footprint within the hand's half length
    of the hover point (a bowl under an open drawer, a wine bottle beside it)."""
    start, hover = np.asarray(start, dtype=np.float64), np.asarray(hover, dtype=np.float64)
    need = -np.inf
    for t in np.linspace(0.0, 1.0, CLEARANCE.approach_samples):
        p = start + t * (hover - start)
        tip = p[2] - HAND.fingertip_drop
        for lo, hi in boxes:
            if hi[2] + CLEARANCE.approach_band < tip:
                continue  # the fingertips pass over it
            gap = np.maximum(np.maximum(lo[:2] - p[:2], p[:2] - hi[:2]), 0.0)  # from the hand to the box's footprint
            if float(np.linalg.norm(gap)) < HAND.finger_reach:
                need = max(need, float(hi[2]) + HAND.fingertip_drop + CLEARANCE.approach_margin)
    if need <= hover[2]:
        return None
    for lo, hi in ceilings:
        gap = np.maximum(np.maximum(lo[:2] - hover[:2], hover[:2] - hi[:2]), 0.0)
        if hover[2] < lo[2] < need + HAND.height and float(np.linalg.norm(gap)) < HAND.half_length:
            return None
    return need


def _hand_frame(yaw: float) -> tuple[tuple[np.ndarray, float], tuple[np.ndarray, float]]:
    """The upright hand's footprint at ``yaw``: (unit axis, half extent) along the finger axis and across it."""
    axis = np.array([-np.sin(yaw), np.cos(yaw)])  # the finger axis
    return (axis, HAND.half_length), (np.array([-axis[1], axis[0]]), HAND.half_width)


def overhanging(
    pt: np.ndarray, yaw: float, overhangs: Sequence[tuple[np.ndarray, np.ndarray]], lift: float
) -> list[np.ndarray]:
    """The ``overhangs`` boxes ``(lo, hi)`` over an upright hand gripping at ``pt`` with ``yaw``: their underside
    less than ``lift`` m over the hand's underside, their footprint overlapping the hand's (``HAND.half_length``
    along the finger axis, ``HAND.half_width`` across); each as its four horizontal corners relative to ``pt``."""
    frame = _hand_frame(yaw)
    underside = float(pt[2]) + HAND.underside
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
    of what stands over it (an open drawer above a bowl: lifted straight up, the hand's body meets the drawer's
    underside and the lift stops there, the bowl still on the table).

    The hand's footprint (``HAND.half_length`` along the finger axis, ``HAND.half_width`` across, around the
    grasp point ``pt`` at ``yaw``) must clear every ``overhangs`` box ``(lo, hi)`` that it lies under and whose
    underside the hand's underside meets within ``lift`` m. Tried: the four directions of the hand's axes, each the
    shortest travel that clears them all by ``CLEARANCE.slide_margin``; a direction that needs more than
    ``CLEARANCE.max_slide``, or drags the ``held`` object's box through a ``neighbours`` box whose top stands
    ``CLEARANCE.slide_past`` or more over its bottom, is out. Returns the shortest world shift (3,), zeros when
    nothing overhangs, None when every direction is blocked."""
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
            travel = max(float((c @ d).max()) + h + CLEARANCE.slide_margin for c in over)
            if travel > CLEARANCE.max_slide:
                continue
            shift = np.array([d[0] * travel, d[1] * travel, 0.0])
            # the box the held object sweeps on its way (its start and end boxes' hull)
            slo, shi = np.minimum(olo, olo + shift), np.maximum(ohi, ohi + shift)
            dragged_into = any(
                nhi[2] > olo[2] + CLEARANCE.slide_past
                and overlap(slo, shi, nlo, nhi)
                and not overlap(olo, ohi, nlo, nhi)
                for nlo, nhi in neighbours
            )
            if not dragged_into and (best is None or travel < float(np.linalg.norm(best))):
                best = shift
    return best


def unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)
