"""Motion-consistent segmentation (TempoVLA Section 3.2, Algorithm 1 line 2).

Every frame of every arm gets one of four motion modes by magnitude thresholds:

====  =====================  ====================================
mode  name                   condition
====  =====================  ====================================
0     ``still``              neither translation nor rotation moves
1     ``translate``          translation only
2     ``rotate``             rotation only
3     ``translate_rotate``   both
====  =====================  ====================================

A segment boundary is placed at every mode change, at every direction reversal (the cosine between consecutive
translation or rotation directions of a moving frame falls below ``cos(direction_threshold_deg)``), and at every gripper
event (``|change| > 0.5``). Gripper events are hard anchors: nothing ever merges across them. Each arm is segmented on
its own motion and the boundaries of all arms are merged, so the arms stay in step after re-timing.

Real teleoperation is noisy: a single jittery frame would otherwise cut a segment of one frame and, at high speed,
such a segment cannot shrink below one output step. ``min_length`` therefore merges segments shorter than that into a
neighbour (never across an anchor); ``min_length=1`` is the paper's behaviour exactly.
"""

from __future__ import annotations

import numpy as np

from tempovla.retime.layout import ActionLayout
from tempovla.retime.rotations import quat_to_rotvec, to_quat, to_rotvec

MODE_NAMES = ("still", "translate", "rotate", "translate_rotate")
GRIPPER_SWITCH = 0.5

#: Default magnitude thresholds (translation-like, rotation) below which a frame counts as not moving, in action
#: units. For LIBERO / robosuite OSC_POSE actions in [-1, 1], 0.02 is 1 mm and 0.01 is 0.005 rad per step.
DEFAULT_MOTION_EPS = (0.02, 0.01)
#: Defaults chosen on the real robosuite teleoperation demos (see docs/RESULTS.md): without them the paper's raw rule
#: cuts those demos into segments of about 5 frames, mostly from single jittery frames.
DEFAULT_MIN_LENGTH = 3
DEFAULT_SMOOTH = 5


def motion_signals(actions: np.ndarray, layout: ActionLayout, arm: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame translation-like and rotation motion of one arm, ``(T, n)`` and ``(T, 3)``.

    Translation-like motion is the translation increment, the joint velocity, or the step between consecutive absolute
    position / joint targets; rotation motion is the increment (or the step between absolute orientations) in so(3).
    """
    lin: list[np.ndarray] = []
    rot: list[np.ndarray] = []
    for part in layout.parts:
        if part.arm != arm:
            continue
        x = actions[:, part.cols]
        if part.kind in ("translation", "joint_velocity"):
            lin.append(x)
        elif part.kind in ("abs_position", "abs_joint"):
            lin.append(np.diff(x, axis=0, prepend=x[:1]))
        elif part.kind == "rotation":
            rot.append(to_rotvec(x, part.rotation))
        elif part.kind == "abs_rotation":
            q = to_quat(x, part.rotation)
            prev = np.concatenate([q[:1], q[:-1]])
            # relative rotation prev^-1 * q, as a quaternion product with the conjugate of prev
            rot.append(quat_to_rotvec(_quat_mul(_quat_conj(prev), q)))
    t = len(actions)
    lin_arr = np.concatenate(lin, axis=1) if lin else np.zeros((t, 0))
    rot_arr = np.concatenate(rot, axis=1) if rot else np.zeros((t, 0))
    return lin_arr, rot_arr


def motion_modes(
    actions: np.ndarray, layout: ActionLayout, arm: int = 0, motion_eps: tuple[float, float] = DEFAULT_MOTION_EPS
) -> np.ndarray:
    """Motion mode (0..3, see :data:`MODE_NAMES`) of each frame of one arm, ``(T,)`` int."""
    lin, rot = motion_signals(actions, layout, arm)
    return _modes(lin, rot, motion_eps)


def _modes(lin: np.ndarray, rot: np.ndarray, motion_eps: tuple[float, float]) -> np.ndarray:
    moving = np.linalg.norm(lin, axis=1) > motion_eps[0] if lin.shape[1] else np.zeros(len(lin), bool)
    turning = np.linalg.norm(rot, axis=1) > motion_eps[1] if rot.shape[1] else np.zeros(len(rot), bool)
    return moving.astype(np.int64) + 2 * turning.astype(np.int64)


def _reversals(vec: np.ndarray, active: np.ndarray, cos_threshold: float) -> np.ndarray:
    """cut[t] for t >= 1: both frames move and their directions differ by more than the threshold."""
    if vec.shape[1] == 0:
        return np.zeros(len(vec) - 1, bool)
    norm = np.linalg.norm(vec, axis=1)
    unit = vec / np.where(norm > 0, norm, 1.0)[:, None]
    cos = np.einsum("ti,ti->t", unit[1:], unit[:-1])
    return active[1:] & active[:-1] & (cos < cos_threshold)


def segment(
    actions: np.ndarray,
    layout: ActionLayout,
    *,
    direction_threshold_deg: float = 90.0,
    motion_eps: tuple[float, float] = DEFAULT_MOTION_EPS,
    min_length: int = DEFAULT_MIN_LENGTH,
    smooth: int = DEFAULT_SMOOTH,
) -> np.ndarray:
    """Cut a demonstration into motion-consistent segments.

    Args:
        actions: ``(T, D)`` actions, ``D == layout.dim``.
        layout: what each column means.
        direction_threshold_deg: a direction change larger than this cuts (paper: 90 on LIBERO, 60 on the real robot).
        motion_eps: (translation-like, rotation) magnitude below which a frame does not move in that channel.
        min_length: segments shorter than this are merged into a neighbour, never across a gripper anchor.
        smooth: width of the centred moving average applied to the motion signals before thresholds and directions
            are evaluated (1 = raw frames, as in the paper); it keeps teleoperation jitter from flipping modes.

    Returns:
        ``(K + 1,)`` int64 boundaries ``[0, b_1, ..., T]``: segment ``k`` is ``actions[b_k:b_{k+1}]``.
    """
    actions = np.asarray(actions, dtype=np.float64)
    t = len(actions)
    if t == 0:
        raise ValueError("cannot segment an empty episode")
    if not 0.0 < direction_threshold_deg <= 180.0:
        raise ValueError(f"direction_threshold_deg must be in (0, 180], got {direction_threshold_deg}")
    if min_length < 1:
        raise ValueError(f"min_length must be >= 1, got {min_length}")
    if smooth < 1:
        raise ValueError(f"smooth must be >= 1, got {smooth}")
    cos_threshold = float(np.cos(np.deg2rad(direction_threshold_deg)))

    cut = np.zeros(max(t - 1, 0), bool)  # cut[i]: a boundary between frame i and i + 1
    for arm in layout.arms:
        lin, rot = (_moving_average(x, smooth) for x in motion_signals(actions, layout, arm))
        modes = _modes(lin, rot, motion_eps)
        cut |= modes[1:] != modes[:-1]
        cut |= _reversals(lin, (modes & 1) > 0, cos_threshold)
        cut |= _reversals(rot, (modes & 2) > 0, cos_threshold)
    anchor = np.zeros_like(cut)
    for col in layout.gripper_columns:
        anchor |= np.abs(np.diff(actions[:, col])) > GRIPPER_SWITCH
    cut |= anchor

    starts = np.flatnonzero(cut) + 1
    bounds = np.concatenate([[0], starts, [t]]).astype(np.int64)
    if min_length > 1 and len(bounds) > 2:
        is_anchor = np.concatenate([[True], anchor[starts - 1], [True]])
        bounds = _merge_short(bounds, is_anchor, min_length)
    return bounds


def _moving_average(x: np.ndarray, width: int) -> np.ndarray:
    """Centred moving average along time with edge padding, ``(T, n) -> (T, n)``."""
    if width <= 1 or x.shape[1] == 0 or len(x) == 1:
        return x
    left = width // 2
    padded = np.concatenate([np.repeat(x[:1], left, 0), x, np.repeat(x[-1:], width - 1 - left, 0)])
    cum = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(padded, axis=0)])
    return (cum[width:] - cum[:-width]) / width


def _merge_short(bounds: np.ndarray, is_anchor: np.ndarray, min_length: int) -> np.ndarray:
    """Drop boundaries so that no segment is shorter than ``min_length`` unless anchors on both sides forbid it."""
    b = bounds.tolist()
    anc = is_anchor.tolist()
    i = 0
    while i < len(b) - 1:
        if b[i + 1] - b[i] >= min_length:
            i += 1
            continue
        # Prefer to absorb the short segment into its shorter free neighbour; anchors (and the ends) never move.
        left_free = not anc[i]
        right_free = not anc[i + 1]
        if left_free and right_free:
            left_len = b[i] - b[i - 1]
            right_len = b[i + 2] - b[i + 1]
            drop = i if left_len <= right_len else i + 1
        elif left_free:
            drop = i
        elif right_free:
            drop = i + 1
        else:
            i += 1
            continue
        del b[drop]
        del anc[drop]
        i = max(drop - 1, 0)
    return np.asarray(b, dtype=np.int64)


def segment_modes(
    actions: np.ndarray, layout: ActionLayout, bounds: np.ndarray, motion_eps: tuple[float, float] = DEFAULT_MOTION_EPS
) -> np.ndarray:
    """Majority motion mode of each segment (of arm 0 for single-arm layouts; the max over arms otherwise), ``(K,)``."""
    per_arm = np.stack([motion_modes(actions, layout, arm, motion_eps) for arm in layout.arms])
    frame_mode = per_arm.max(axis=0)
    out = np.empty(len(bounds) - 1, np.int64)
    for k in range(len(bounds) - 1):
        out[k] = np.bincount(frame_mode[bounds[k] : bounds[k + 1]], minlength=4).argmax()
    return out


def _quat_conj(q: np.ndarray) -> np.ndarray:
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )
