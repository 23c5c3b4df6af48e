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

``mode="exact"`` (the default) uses one grid per episode, ``tau = (m + j*q) / p``, with a random phase m ~ U{0..q-1}
that carries the fractional remainder across segments; the grid point nearest each segment boundary is moved onto the
boundary, so the step at a boundary covers between s/2 and 3s/2 source frames. Every frame is re-timed, knots are every
source frame (the motion's shape inside a chunk is kept), and the realised ratio ``T / T'`` equals s up to one step per
episode (plus one per segment shorter than s).

All arithmetic on the time map is in integers (units of 1/p), so validity is exact.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import NamedTuple

import numpy as np

from tempovla.common import check_speed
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
        frac = Fraction(check_speed(speed)).limit_denominator(max_denominator)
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
    batch = retime_batch(
        [actions],
        speed,
        layout,
        rng=rng,
        mode=mode,
        boundaries=None if boundaries is None else [boundaries],
        max_denominator=max_denominator,
        validate=validate,
    )
    return batch.episode(0)


@dataclass(frozen=True)
class RetimedBatch:
    """Several demonstrations re-timed in one call, stored back to back.

    Attributes:
        actions: ``(N', D)`` all re-timed actions; episode ``i`` is ``actions[offsets[i]:offsets[i + 1]]``.
        valid: ``(N',)`` bool.
        source: ``(N',)`` int, the source frame *within its episode*, -1 where not valid.
        offsets: ``(E + 1,)`` output offsets of the episodes.
        speed, requested_speed: as in :class:`Retimed`.
    """

    actions: np.ndarray
    valid: np.ndarray
    source: np.ndarray
    offsets: np.ndarray
    speed: Fraction
    requested_speed: float
    _points: np.ndarray  # (N' + 1,) time points in units of 1 / p, on the concatenated source timeline
    _bounds: np.ndarray  # (K + 1,) concatenated source boundaries
    _out_bounds: np.ndarray  # (K + 1,) output index of each segment start
    _in_offsets: np.ndarray  # (E + 1,) source offsets of the episodes
    _seg_offsets: np.ndarray  # (E + 1,) index of each episode's first segment

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def episode(self, i: int) -> Retimed:
        """Episode ``i`` as a :class:`Retimed`."""
        o0, o1 = self.offsets[i], self.offsets[i + 1]
        s0, s1 = self._seg_offsets[i], self._seg_offsets[i + 1]
        t0 = self._in_offsets[i]
        p = self.speed.denominator
        return Retimed(
            self.actions[o0:o1],
            self.valid[o0:o1],
            self.source[o0:o1],
            self.speed,
            self.requested_speed,
            (self._points[o0 : o1 + 1] - t0 * p) / p,
            self._bounds[s0 : s1 + 1] - t0,
            self._out_bounds[s0 : s1 + 1] - o0,
        )


def retime_batch(
    episodes: Sequence[np.ndarray],
    speed: float,
    layout: ActionLayout,
    *,
    rng: np.random.Generator | int | None,
    mode: str = "exact",
    boundaries: Sequence[np.ndarray] | None = None,
    max_denominator: int = DEFAULT_MAX_DENOMINATOR,
    validate: bool = True,
) -> RetimedBatch:
    """Re-time several demonstrations to one speed in a single vectorised pass (same arguments as :func:`retime`).

    Each episode gets its own random offsets, exactly as if re-timed alone; the per-call overhead is paid once, which
    is what makes bulk re-timing (a training batch, dataset statistics) fast.
    """
    if mode not in MODES:
        raise ValueError(f"unknown re-timing mode {mode!r}; expected one of {', '.join(MODES)}")
    frac = speed_fraction(speed, max_denominator)
    if len(episodes) == 0:
        raise ValueError("retime_batch needs at least one episode")
    if validate:
        arrays = [
            validate_actions(a, layout, "actions" if len(episodes) == 1 else f"episode {i}")
            for i, a in enumerate(episodes)
        ]
    else:
        arrays = [np.asarray(a, dtype=np.float64) for a in episodes]
    if boundaries is None:
        bound_list = [segment(a, layout) for a in arrays]
    else:
        if len(boundaries) != len(arrays):
            raise ValueError(f"got {len(boundaries)} boundary arrays for {len(arrays)} episodes")
        bound_list = [np.asarray(b, dtype=np.int64) for b in boundaries]
        if validate:
            for b, a in zip(bound_list, arrays, strict=True):
                if b[0] != 0 or b[-1] != len(a) or np.any(np.diff(b) <= 0):
                    raise ValueError(f"boundaries must increase strictly from 0 to {len(a)}, got {b.tolist()}")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    q, p = frac.numerator, frac.denominator

    lengths = np.array([len(a) for a in arrays])
    in_offsets = np.concatenate([[0], np.cumsum(lengths)])
    n_segs = np.array([len(b) - 1 for b in bound_list])
    seg_offsets = np.concatenate([[0], np.cumsum(n_segs)])
    actions = arrays[0] if len(arrays) == 1 else np.concatenate(arrays)
    # Concatenated boundaries: each episode's starts, shifted, then the overall end.
    bounds = np.concatenate([b[:-1] + off for b, off in zip(bound_list, in_offsets, strict=False)] + [in_offsets[-1:]])
    total = int(in_offsets[-1])

    if q == p:  # speed 1: the identity, bit for bit
        points = np.arange(total + 1, dtype=np.int64)
        local = points[:-1] - np.repeat(in_offsets[:-1], lengths)
        return RetimedBatch(
            actions.copy(),
            np.ones(total, bool),
            local,
            in_offsets.copy(),
            frac,
            float(speed),
            points,
            bounds,
            bounds.copy(),
            in_offsets,
            seg_offsets,
        )

    if mode == "exact":
        points, lo, hi, weight, out_bounds = _exact_grid(bound_list, in_offsets, q, p, gen)
    else:
        points, lo, hi, weight, out_bounds = _paper_grid(bounds, q, p, gen)
    start_frame = np.minimum(points[:-1] // p, total - 1)
    # A step that is exactly one whole source frame copies it verbatim (passthrough frames, and no round-off).
    on_frame = points[:-1] % p == 0
    whole = on_frame & (np.diff(points) == p)
    out = apply_time_map(actions, layout, lo, hi, weight, start_frame, whole, in_offsets[1:-1])
    out_offsets = out_bounds[seg_offsets]
    episode_of_step = np.repeat(np.arange(len(arrays)), np.diff(out_offsets))
    source = np.where(on_frame, points[:-1] // p - in_offsets[episode_of_step], -1)
    return RetimedBatch(
        out, on_frame, source, out_offsets, frac, float(speed), points, bounds, out_bounds, in_offsets, seg_offsets
    )


# ------------------------------------------------------------------------------------------------------ time maps
# Each builder returns, for the T' + 1 time points (integers, units of 1/p, on the concatenated timeline): the
# points, the knot interval [lo, hi] (source frames) each point lies in, its weight w in [0, 1) inside it, and the
# output index of every segment start plus the end.


def _exact_grid(bound_list: list[np.ndarray], in_offsets: np.ndarray, q: int, p: int, rng: np.random.Generator):
    n_eps = len(bound_list)
    phases = rng.integers(q, size=n_eps)
    # Every episode's boundaries, including its end (so an episode join appears twice, once per side).
    entries = np.concatenate([b + off for b, off in zip(bound_list, in_offsets, strict=False)]) * p
    sizes = np.array([len(b) for b in bound_list])
    entry_ep = np.repeat(np.arange(n_eps), sizes)
    phase = phases[entry_ep]
    # Nearest grid index (round half up) of each boundary on its episode's grid m + j*q, forced strictly increasing
    # inside an episode so that every segment keeps at least one step. The per-episode lift keeps the running
    # maximum from leaking from one episode into the next.
    nearest = (2 * (entries - phase) + q) // (2 * q)
    k = np.arange(len(entries))
    lift = (2 * (int(entries[-1]) // q + len(entries) + 2)) * entry_ep
    j_at = np.maximum.accumulate(nearest - k + lift) - lift + k
    is_start = np.ones(len(entries), bool)
    is_start[np.cumsum(sizes) - 1] = False  # an episode's last entry starts no segment
    j_start = j_at[is_start]
    counts = j_at[1:][is_start[:-1]] - j_start
    seg_phase = phase[is_start]
    seg_start_units = entries[is_start]
    piece = np.repeat(np.arange(len(counts)), counts)
    within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    points = np.where(within == 0, seg_start_units[piece], seg_phase[piece] + (j_start[piece] + within) * q)
    points = np.append(points, entries[-1])
    lo = points // p
    weight = (points - lo * p) / p
    hi = np.minimum(lo + 1, entries[-1] // p)
    return points, lo, hi, weight, np.concatenate([[0], np.cumsum(counts)])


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
    seg_out = np.concatenate([[0], np.cumsum(offsets + n_chunks * p + trail)])
    t = bounds[-1]
    return (
        np.append(points, t * p),
        np.append(lo, t),
        np.append(np.minimum(hi, t), t),
        np.append(weight, 0.0),
        seg_out,
    )


def apply_time_map(
    actions: np.ndarray,
    layout: ActionLayout,
    lo: np.ndarray,
    hi: np.ndarray,
    weight: np.ndarray,
    start_frame: np.ndarray,
    whole: np.ndarray,
    episode_starts: np.ndarray | None = None,
) -> np.ndarray:
    """Read the re-timed actions off a time map of ``T' + 1`` points.

    Args:
        actions: ``(T, D)`` source actions.
        layout: what each column means.
        lo, hi: ``(T' + 1,)`` the knot interval (source frames) of each time point.
        weight: ``(T' + 1,)`` the point's position in ``[0, 1)`` inside its knot interval.
        start_frame: ``(T',)`` the source frame each output step begins in (its gripper value is copied).
        whole: ``(T',)`` steps that are exactly one whole source frame, copied verbatim.
        episode_starts: where later episodes begin when several are concatenated (the pose path restarts there).

    Returns:
        ``(T', D)`` re-timed actions.
    """
    out = np.empty((len(lo) - 1, actions.shape[1]))
    tmap = _TimeMap(lo, hi, weight, start_frame, whole)
    _write_additive(out, actions, layout, tmap)
    _write_poses(out, actions, layout, tmap, episode_starts)
    for part in layout.parts:
        if part.kind == "gripper":  # a switch, not a motion: each step keeps the value of the frame it begins in
            out[:, part.cols] = actions[start_frame, part.cols]
    return out


class _TimeMap(NamedTuple):
    """:func:`apply_time_map`'s time map (its arguments of the same names)."""

    lo: np.ndarray
    hi: np.ndarray
    weight: np.ndarray
    start_frame: np.ndarray
    whole: np.ndarray


def _write_additive(out: np.ndarray, actions: np.ndarray, layout: ActionLayout, tmap: _TimeMap) -> None:
    """The additive columns (translation, rotation in so(3), joint velocity) of :func:`apply_time_map`: each output
    step is the motion of the cumulative path between its two time points."""
    lo, hi, weight, start_frame, whole = tmap
    add_parts = [part for part in layout.parts if part.kind in ADDITIVE_KINDS]
    if not add_parts:
        return
    t = len(actions)
    widths = [3 if pt.kind == "rotation" else pt.width for pt in add_parts]
    incr = np.empty((t + 1, sum(widths)))  # one extra row: frame T moves nothing
    incr[t] = 0.0
    col = 0
    for pt, w in zip(add_parts, widths, strict=True):
        incr[:t, col : col + w] = _as_tangent(actions[:, pt.cols], pt)
        col += w
    # With C the cumulative motion, linear between knots, and D(i) = C[hi_i] - C[lo_i] the motion of point i's
    # knot interval: out_j = C(tau_{j+1}) - C(tau_j) = (C[lo_{j+1}] - C[lo_j]) + w_{j+1} D(j+1) - w_j D(j).
    # Each bracket is summed locally (a few frames) instead of differencing a running total, so round-off stays
    # at the scale of the step, not of the whole episode, and a batch equals its episodes re-timed one by one.
    if np.all(hi - lo <= 1):  # knots at every frame (exact mode)
        knot = incr[lo]
    else:  # knots at chunk ends (paper mode): sum each knot interval once, then share it between its points
        first = np.concatenate([[True], lo[1:] != lo[:-1]])
        interval_sums = np.add.reduceat(incr, lo[first], axis=0)
        knot = interval_sums[np.cumsum(first) - 1]
    knot[hi == lo] = 0.0
    wk = weight[:, None] * knot
    if np.all((lo[1:] == lo[:-1]) | (lo[1:] == hi[:-1])):  # no step spans more than one knot interval
        bracket = np.where((lo[1:] > lo[:-1])[:, None], knot[:-1], 0.0)
    else:
        bracket = _range_sum(incr, lo[:-1], lo[1:])
    steps = bracket + wk[1:] - wk[:-1]
    steps[whole] = incr[start_frame[whole]]
    col = 0
    for part, w in zip(add_parts, widths, strict=True):
        block = steps[:, col : col + w]
        col += w
        if part.kind == "rotation" and part.rotation != "axis_angle":
            block = from_rotvec(block, part.rotation)
            block[whole] = actions[start_frame[whole], part.cols]
        out[:, part.cols] = block


def _write_poses(
    out: np.ndarray, actions: np.ndarray, layout: ActionLayout, tmap: _TimeMap, episode_starts: np.ndarray | None
) -> None:
    """The absolute columns (positions, joint targets, orientations) of :func:`apply_time_map`: each output step's
    target is the pose path read at the step's end point (SLERP for orientations)."""
    end_lo, end_hi, end_w = tmap.lo[1:], tmap.hi[1:], tmap.weight[1:]
    exact_end = end_w == 0
    starts = np.zeros(0, np.int64) if episode_starts is None else np.asarray(episode_starts, np.int64)

    def pose_paths(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # P(k) is the target of source step k - 1. The pose before an episode's first target is unknown, so the path
        # starts by holding that first target: P(start) = P(start + 1). With episodes back to back, frame index
        # `start` is both the end of one episode and the start of the next: a knot's lower end (always inside its
        # episode) reads the restarted path, its upper end and a step that ends exactly on a frame read the plain one.
        plain = np.concatenate([values[:1], values])
        restarted = plain.copy()
        restarted[starts] = values[starts]
        return restarted, plain

    for part in layout.parts:
        if part.kind not in ("abs_position", "abs_joint", "abs_rotation"):
            continue
        lower, upper = pose_paths(actions[:, part.cols])
        if part.kind == "abs_rotation":
            q_lower, q_upper = pose_paths(to_quat(actions[:, part.cols], part.rotation))
            val = from_quat(slerp(q_lower[end_lo], q_upper[end_hi], end_w), part.rotation)
        else:
            val = lower[end_lo] + end_w[:, None] * (upper[end_hi] - lower[end_lo])
        out[:, part.cols] = np.where(exact_end[:, None], upper[end_lo], val)


def _range_sum(incr: np.ndarray, start: np.ndarray, stop: np.ndarray) -> np.ndarray:
    """``out[i] = incr[start[i]:stop[i]].sum(0)`` for short ranges, summed in order, vectorised over ``i``."""
    span = stop - start
    pad = len(incr) - 1  # the zero row: ranges that are already complete add it
    out = incr[np.where(span > 0, start, pad)]
    for k in range(1, int(span.max()) if len(span) else 0):
        out = out + incr[np.where(span > k, start + k, pad)]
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
