"""The hand and the pure geometry the skills plan with: gripper orientations, the Panda hand's size, footprints,
doorways and clearances. Numpy only: every function here is a function of boxes and poses, testable without a
simulator.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: The default top-down gripper orientation (world frame): gripper x-axis (the finger closing axis) along world +y,
#: z-axis pointing down. LIBERO's robot starts in (almost) this orientation.
R_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
GRIP_OPEN, GRIP_CLOSE = -1.0, 1.0
#: Finger opening (m) under which a grasp is weak: the Panda's fingers are position servos (kp 1000, at most 20 N)
#: whose squeeze is proportional to how far they stand from closed, so a thin wall (a bowl's or a mug's rim, 4 to
#: 16 mm) is held with 2 to 8 N and creeps out of the fingers, about 1 mm per step while it hangs (libero_goal task 3,
#: traced); a can (6 cm) is squeezed at the 20 N limit.
WEAK_GRIP = 0.02
#: finger opening (m) at or under which the fingers closed on nothing (fully closed reads about 0.001)
EMPTY_GRIP = 0.003


#: Objects taller than this (m) are bottles and cartons, gripped by the neck near the top (they tip easily).
TALL = 0.1
#: How far (m) the Panda palm's underside, between the fingers, stands above the grasp point (the end-effector
#: site): traced on libero_goal task 9, where the wine bottle's neck top first touched the hand at 3.1 cm (the
#: hand's body reaches lower at its sides: ``skills.HAND_UNDERSIDE``).
PALM_ABOVE_GRASP = 0.031
#: What reaches into the palm narrower than this (m) is a bottle's neck (the wine bottle's: 1.4 cm).
NECK_WIDTH = 0.03
#: How far (m) the open fingertips hang below the grasp point (from the fingers' collision geometry).
FINGERTIP_DROP = 0.013
#: The open fingers' clear gap (m, between the pads: 7.8 cm measured, less a few millimetres of aim): an object
#: wider than this across its short side cannot be gripped about its body (a moka pot's hexagon: 8.2 cm across
#: its corners).
OPEN_GAP = 0.075
#: Orientation error (rad, 11.5 degrees) over which the hand is still turning at the hover point: the pick waits
#: there until it is under (a person lines the fingers up before going down). A pick after the stove knob's turn
#: started down with the hand 89 degrees short of its yaw and tilted 20 degrees, one finger 4 cm under the other
#: (libero_10 task 2). At 0.1 rad, just over the rotation dead band, the residual of two in three ordinary picks
#: waited too (libero_object: 33 of 50 demos changed, 2.5% longer).
LINE_UP_TOL = 0.2
#: A knob stands at least this far (m) above the rest of an object's top (a moka pot's lid knob: 1.9 cm).
KNOB_RISE = 0.012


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
    boxes: list[tuple[np.ndarray, np.ndarray]], *, rise: float = KNOB_RISE, max_width: float = NECK_WIDTH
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
    if np.linalg.norm(handle) <= 0.005:
        return u
    h = unit(handle)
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


def unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)
