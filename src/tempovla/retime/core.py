"""Re-timing a demonstration to a speed s (VSTA, TempoVLA Section 3.2 and Algorithm 1).

How it works
------------
Both modes build a *time map*: an increasing list of source times ``tau_0 = 0 < tau_1 < ... < tau_T' = T`` (in source
frames); output step ``j`` covers the source interval ``[tau_j, tau_{j+1})``. Every segment boundary of the source is
one of the ``tau``, so no output step ever straddles two segments (or a gripper switch). The action parts are then read
off the time map:

* additive parts: ``out_j = C(tau_{j+1}) - C(tau_j)``, where ``C`` is the cumulative motion, linear between *knots*;
* absolute targets: ``out_j = P(tau_{j+1})``, the pose path linearly interpolated (SLERP for orientations) between
  knots, with ``P(k)`` the target of source step ``k - 1`` (and ``P(0) = P(1)``: the pose before the first target is
  unknown, so the path starts by holding the first target);
* gripper: the value of the source frame where the step begins, copied, never averaged.

Output step ``j`` is *valid* when ``tau_j`` is an integer: it begins at a real source observation, ``source[j]``.

``mode="paper"`` is Algorithm 1 as written: s = q/p in lowest terms; per segment an offset r ~ U{0..q-1}; the first r
frames and the trailing remainder (< q frames) pass through verbatim; each q-frame chunk in between becomes p equal
steps (knots only at chunk ends). The passthrough frames stay at 1x, so the realised ratio falls short of s.

``mode="exact"`` (the default) uses one global grid ``tau = (m + j*q) / p`` with a random phase m ~ U{0..q-1} that carries
the fractional remainder across segments; the grid point nearest each segment boundary is moved onto the boundary.
Every frame is re-timed, knots are every source frame (the motion's shape inside a chunk is kept), and the realised
ratio ``T / T'`` equals s up to one step per episode.

All arithmetic on the time map is in integers (units of 1/p), so validity is exact.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from tempovla.retime.layout import ADDITIVE_KINDS, ActionLayout
from tempovla.retime.rotations import check_rotation, from_quat, from_rotvec, slerp, to_quat, to_rotvec
from tempovla.retime.segment import segment

MODES = ("exact", "paper")
#: Largest denominator used when a float speed is turned into q/p (0.75 -> 3/4, 1.3 -> 13/10, 1/3 -> 1/3).
DEFAULT_MAX_DENOMINATOR = 32


@dataclass(frozen=True)
class Retimed:
    """A re-timed demonstration.

    Attributes:
        actions: ``(T', D)`` re-timed actions.
        valid: ``(T',)`` bool, the output step begins at a real source observation.
        source: ``(T',)`` int, that source frame's index, -1 where not valid.
        speed: the speed actually used, as the fraction q/p.
        requested_speed: the speed asked for.
        time: ``(T' + 1,)`` float, the source time (in frames) at which each output step begins, plus the end ``T``.
        bounds: ``(K + 1,)`` the source segment boundaries used.
        out_bounds: ``(K + 1,)`` the output index at which each segment begins, plus ``T'``.
    """

    actions: np.ndarray
    valid: np.ndarray
    source: np.ndarray
    speed: Fraction
    requested_speed: float
    time: np.ndarray
    bounds: np.ndarray
    out_bounds: np.ndarray

    @property
    def data_ratio(self) -> float:
        """Realised speed, source length over output length (the paper's Data Ratio)."""
        return float(self.bounds[-1]) / len(self.actions)


def speed_fraction(speed: float, max_denominator: int = DEFAULT_MAX_DENOMINATOR) -> Fraction:
    """``speed`` as the fraction q/p in lowest terms with ``p <= max_denominator``; rejects speed <= 0, NaN and inf."""
    if isinstance(speed, Fraction):
        frac = speed
    else:
        try:
            value = float(speed)
        except (TypeError, ValueError):
            raise ValueError(f"speed must be a positive number, got {speed!r}") from None
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"speed must be a positive finite number, got {speed!r}")
        frac = Fraction(value).limit_denominator(max_denominator)
    if frac <= 0:
        raise ValueError(f"speed {float(speed)!r} is too small for a denominator of at most {max_denominator}")
    return frac


def validate_actions(actions: np.ndarray, layout: ActionLayout, what: str = "actions") -> np.ndarray:
    """Return ``actions`` as float64 ``(T, D)`` or raise ``ValueError`` naming the problem."""
    arr = np.asarray(actions)
    if arr.ndim != 2:
        raise ValueError(f"{what} must be a 2-D (T, D) array, got shape {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError(f"{what} is an empty episode (0 steps)")
    if arr.shape[1] != layout.dim:
        raise ValueError(f"{what} has width {arr.shape[1]}, layout {layout.name!r} expects {layout.dim}")
    arr = arr.astype(np.float64, copy=False)
    finite = np.isfinite(arr)
    if not finite.all():
        t, d = np.argwhere(~finite)[0]
        raise ValueError(f"{what} has a non-finite value {arr[t, d]} at step {t}, column {d}")
    for part in layout.parts:
        if part.rotation is not None:
            check_rotation(arr[:, part.cols], part.rotation, f"{what} columns {part.start}:{part.stop}")
    return arr


def retime(
    actions: np.ndarray,
    speed: float,
    layout: ActionLayout,
    *,
    rng: np.random.Generator | int | None,
    mode: str = "exact",
    boundaries: np.ndarray | None = None,
    max_denominator: int = DEFAULT_MAX_DENOMINATOR,
    validate: bool = True,
) -> Retimed:
    """Re-time one demonstration to ``speed`` (``> 1`` faster, ``< 1`` slower).

    Args:
        actions: ``(T, D)`` actions described by ``layout``.
        speed: target speed s; turned into q/p with ``p <= max_denominator`` (reported in ``Retimed.speed``).
        layout: what each column means.
        rng: the source of the random chunk-start offsets; draw a fresh one each time a demonstration is sampled.
        mode: ``"exact"`` (default, every frame re-timed, exact ratio) or ``"paper"`` (Algorithm 1 as written).
        boundaries: precomputed ``segment(actions, layout)``; segmentation is speed-independent, so data loaders
            compute it once per demonstration.
        max_denominator: bound on p.
        validate: check the input (skip only for data validated once up front).

    Returns:
        The :class:`Retimed` demonstration.
    """
    if mode not in MODES:
        raise ValueError(f"unknown re-timing mode {mode!r}; expected one of {', '.join(MODES)}")
    frac = speed_fraction(speed, max_denominator)
    if validate:
        actions = validate_actions(actions, layout)
    else:
        actions = np.asarray(actions, dtype=np.float64)
    t = len(actions)
    bounds = segment(actions, layout) if boundaries is None else np.asarray(boundaries, dtype=np.int64)
    if validate and (bounds[0] != 0 or bounds[-1] != t or np.any(np.diff(bounds) <= 0)):
        raise ValueError(f"boundaries must increase strictly from 0 to {t}, got {bounds.tolist()}")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    q, p = frac.numerator, frac.denominator

    if q == p:  # speed 1: the identity, bit for bit
        idx = np.arange(t)
        return Retimed(actions.copy(), np.ones(t, bool), idx, frac, float(speed), np.arange(t + 1, dtype=np.float64),
                       bounds, bounds.copy())

    if mode == "exact":
        points, knot_lo, knot_hi, weight, out_bounds = _exact_grid(bounds, q, p, gen)
    else:
        points, knot_lo, knot_hi, weight, out_bounds = _paper_grid(bounds, q, p, gen)
    out = _apply_time_map(actions, layout, points, knot_lo, knot_hi, weight, p)
    valid = points[:-1] % p == 0
    source = np.where(valid, points[:-1] // p, -1)
    return Retimed(out, valid, source, frac, float(speed), points / p, bounds, out_bounds)


# ------------------------------------------------------------------------------------------------------ time maps
# Each builder returns, for the T' + 1 time points (integers, units of 1/p): the points, the knot interval
# [knot_lo, knot_hi] (source frames) each point lies in, its weight w in [0, 1) inside it, and the output segment starts.


def _exact_grid(bounds: np.ndarray, q: int, p: int, rng: np.random.Generator):
    phase = int(rng.integers(q))
    b_units = bounds * p
    # Nearest grid index to each boundary (round half up), forced strictly increasing so every segment keeps a step.
    nearest = (2 * (b_units - phase) + q) // (2 * q)
    k = np.arange(len(bounds))
    j_at_bound = np.maximum.accumulate(nearest - k) + k
    j = np.arange(j_at_bound[0], j_at_bound[-1] + 1)
    points = phase + j * q
    points[j_at_bound - j_at_bound[0]] = b_units
    lo = points // p
    weight = (points - lo * p) / p
    hi = np.minimum(lo + 1, bounds[-1])
    return points, lo, hi, weight, j_at_bound - j_at_bound[0]


def _paper_grid(bounds: np.ndarray, q: int, p: int, rng: np.random.Generator):
    lengths = np.diff(bounds)
    offsets = np.minimum(rng.integers(q, size=len(lengths)), lengths)  # r ~ U{0..q-1}, at most the segment
    n_chunks = (lengths - offsets) // q
    trail = lengths - offsets - n_chunks * q
    # Three pieces per segment: leading passthrough frames, p-step chunks, trailing passthrough frames.
    starts = np.stack([bounds[:-1], bounds[:-1] + offsets, bounds[:-1] + offsets + n_chunks * q], 1).ravel()
    counts = np.stack([offsets, n_chunks * p, trail], 1).ravel()
    is_chunk = np.tile([False, True, False], len(lengths))
    piece = np.repeat(np.arange(len(counts)), counts)
    within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    chunk = is_chunk[piece]
    # Inside a chunk: point i of the chunk sits at chunk_start + i*q/p; knots are the chunk's ends.
    chunk_idx = within // p
    step_in_chunk = within - chunk_idx * p
    lo = np.where(chunk, starts[piece] + chunk_idx * q, starts[piece] + within)
    points = np.where(chunk, lo * p + step_in_chunk * q, lo * p)
    weight = np.where(chunk, step_in_chunk / p, 0.0)
    hi = np.where(chunk, lo + q, lo + 1)
    seg_out = np.concatenate([[0], np.cumsum((offsets + n_chunks * p + trail))])
    t = bounds[-1]
    return (np.append(points, t * p), np.append(lo, t), np.append(np.minimum(hi, t), t), np.append(weight, 0.0),
            seg_out)


def _apply_time_map(actions, layout, points, lo, hi, weight, p):
    t = len(actions)
    n_out = len(points) - 1
    out = np.empty((n_out, actions.shape[1]))
    start_frame = np.minimum(points[:-1] // p, t - 1)
    # A step that is exactly one whole source frame copies it verbatim (passthrough frames, and no round-off).
    whole = (points[:-1] % p == 0) & (np.diff(points) == p)

    add_parts = [part for part in layout.parts if part.kind in ADDITIVE_KINDS]
    if add_parts:
        incr = np.concatenate([_as_tangent(actions[:, pt.cols], pt) for pt in add_parts], axis=1)
        cum = np.zeros((t + 1, incr.shape[1]))
        np.cumsum(incr, axis=0, out=cum[1:])
        at = cum[lo] + weight[:, None] * (cum[hi] - cum[lo])
        steps = np.diff(at, axis=0)
        steps[whole] = incr[start_frame[whole]]
        col = 0
        for part in add_parts:
            w = 3 if part.kind == "rotation" else part.width
            block = steps[:, col:col + w]
            col += w
            if part.kind == "rotation" and part.rotation != "axis_angle":
                block = from_rotvec(block, part.rotation)
                block[whole] = actions[start_frame[whole], part.cols]
            out[:, part.cols] = block

    end_lo, end_hi, end_w = lo[1:], hi[1:], weight[1:]
    exact_end = end_w == 0
    for part in layout.parts:
        if part.kind in ("abs_position", "abs_joint"):
            path = np.concatenate([actions[:1, part.cols], actions[:, part.cols]])  # P(0) = P(1)
            out[:, part.cols] = path[end_lo] + end_w[:, None] * (path[end_hi] - path[end_lo])
        elif part.kind == "abs_rotation":
            quat = to_quat(actions[:, part.cols], part.rotation)
            path = np.concatenate([quat[:1], quat])
            val = from_quat(slerp(path[end_lo], path[end_hi], end_w), part.rotation)
            raw = np.concatenate([actions[:1, part.cols], actions[:, part.cols]])
            out[:, part.cols] = np.where(exact_end[:, None], raw[end_lo], val)
        elif part.kind == "gripper":
            out[:, part.cols] = actions[start_frame, part.cols]
    return out


def _as_tangent(values: np.ndarray, part) -> np.ndarray:
    if part.kind == "rotation":
        return to_rotvec(values, part.rotation)
    return values


def additive_motion(actions: np.ndarray, layout: ActionLayout) -> np.ndarray:
    """``(T, n)`` the additive motion of every step: translation, rotation in so(3), joint velocity, in column order."""
    parts = [pt for pt in layout.parts if pt.kind in ADDITIVE_KINDS]
    if not parts:
        return np.zeros((len(actions), 0))
    return np.concatenate([_as_tangent(actions[:, pt.cols], pt) for pt in parts], axis=1)


def motion_error(actions: np.ndarray, retimed: Retimed, layout: ActionLayout) -> float:
    """Largest absolute difference, over segments and additive dimensions, of the integrated motion before and after.

    The paper's Motion Error (its Table 1), measured per segment, which is stricter than per episode.
    """
    before = additive_motion(np.asarray(actions, dtype=np.float64), layout)
    after = additive_motion(retimed.actions, layout)
    if before.shape[1] == 0:
        return 0.0
    src = np.add.reduceat(before, retimed.bounds[:-1], axis=0)
    dst = np.add.reduceat(after, retimed.out_bounds[:-1], axis=0)
    return float(np.abs(src - dst).max())
