"""Tempo normalization: one calibrated "1x" for a whole dataset (beyond the paper, its "default speed regularization").

Human demonstrators rarely move at one pace: the same reach is slow in one demonstration and brisk in the next. The
paper treats each demonstration's own pace as 1x. ``normalize_tempo`` re-times every motion segment so that its mean
per-step motion matches the dataset's typical value for that motion mode, so that the speed a policy is conditioned on
is a deviation from one calibrated pace. Still segments are left as they are (a pause has no pace to calibrate).

The per-step *pace* of a frame is its translation-like magnitude when it translates, its rotation magnitude when it only
rotates. Segments keep their integrated motion exactly; the number of output steps of each segment is its length over
its own speed, with the fractional remainder carried to the next segment.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from tempovla.retime.core import Retimed, apply_time_map, validate_actions
from tempovla.retime.layout import ActionLayout
from tempovla.retime.segment import DEFAULT_MOTION_EPS, MODE_NAMES, motion_signals, segment

MOVING_MODES = (1, 2, 3)


@dataclass(frozen=True)
class TempoNormalized:
    """Result of :func:`normalize_tempo`.

    Attributes:
        episodes: one :class:`Retimed` per input episode (``valid`` marks steps that start on a source frame).
        segment_speeds: per episode, the speed applied to each segment, ``(K,)``.
        target_pace: per motion mode name, the calibrated per-step magnitude.
        report: per motion mode, ``{"cv_before", "cv_after", "frames_before", "frames_after"}``, and ``"all"``.
    """

    episodes: list[Retimed]
    segment_speeds: list[np.ndarray]
    target_pace: dict[str, float]
    report: dict[str, dict[str, float]]


def frame_pace(
    actions: np.ndarray, layout: ActionLayout, motion_eps: tuple[float, float] = DEFAULT_MOTION_EPS
) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame motion mode ``(T,)`` and pace ``(T,)`` (largest over arms)."""
    modes, paces = [], []
    for arm in layout.arms:
        lin, rot = motion_signals(actions, layout, arm)
        lin_n = np.linalg.norm(lin, axis=1) if lin.shape[1] else np.zeros(len(actions))
        rot_n = np.linalg.norm(rot, axis=1) if rot.shape[1] else np.zeros(len(actions))
        mode = (lin_n > motion_eps[0]).astype(np.int64) + 2 * (rot_n > motion_eps[1])
        modes.append(mode)
        paces.append(np.where(mode & 1, lin_n, rot_n))
    return np.max(modes, axis=0), np.max(paces, axis=0)


def pace_cv(
    episodes: Sequence[np.ndarray], layout: ActionLayout, motion_eps: tuple[float, float] = DEFAULT_MOTION_EPS
) -> dict[str, dict[str, float]]:
    """Coefficient of variation (std / mean) of the per-step pace of moving frames, per motion mode and overall."""
    modes, paces = zip(*(frame_pace(a, layout, motion_eps) for a in episodes), strict=True)
    mode = np.concatenate(modes)
    pace = np.concatenate(paces)
    out: dict[str, dict[str, float]] = {}
    for m in MOVING_MODES:
        sel = pace[mode == m]
        if len(sel) > 1 and sel.mean() > 0:
            out[MODE_NAMES[m]] = {"cv": float(sel.std() / sel.mean()), "frames": len(sel)}
    moving = pace[mode > 0]
    if len(moving) > 1:
        out["all"] = {"cv": float(moving.std() / moving.mean()), "frames": len(moving)}
    return out


def normalize_tempo(
    episodes: Sequence[np.ndarray],
    layout: ActionLayout,
    *,
    boundaries: Sequence[np.ndarray] | None = None,
    target_pace: dict[str, float] | None = None,
    speed_range: tuple[float, float] = (0.25, 4.0),
    motion_eps: tuple[float, float] = DEFAULT_MOTION_EPS,
) -> TempoNormalized:
    """Re-time each segment of each episode so its mean pace matches the dataset's typical pace for its motion mode.

    Args:
        episodes: ``(T_i, D)`` action arrays.
        layout: what each column means.
        boundaries: precomputed segmentations, one per episode (default: :func:`segment` with its defaults).
        target_pace: per mode name, the pace to normalize to (default: the frame-weighted median of segment paces).
        speed_range: per-segment speeds are clipped to this range, so an outlier never explodes or vanishes.
        motion_eps: the still thresholds.

    Returns:
        A :class:`TempoNormalized` with the re-timed episodes and the before / after spread of the pace.
    """
    lo_s, hi_s = speed_range
    if not 0 < lo_s <= 1 <= hi_s or not np.isfinite(hi_s):
        raise ValueError(f"speed_range must satisfy 0 < low <= 1 <= high < inf, got {speed_range}")
    arrays = [validate_actions(a, layout, f"episode {i}") for i, a in enumerate(episodes)]
    if not arrays:
        raise ValueError("normalize_tempo needs at least one episode")
    bounds_list = (
        [segment(a, layout, motion_eps=motion_eps) for a in arrays]
        if boundaries is None
        else [np.asarray(b, dtype=np.int64) for b in boundaries]
    )

    # Per segment: majority moving mode and mean pace over its moving frames.
    seg_info = []  # (episode, k, mode, pace, length)
    for e, (a, b) in enumerate(zip(arrays, bounds_list, strict=True)):
        mode, pace = frame_pace(a, layout, motion_eps)
        for k in range(len(b) - 1):
            m = mode[b[k] : b[k + 1]]
            counts = np.bincount(m, minlength=4)
            seg_mode = int(counts.argmax())
            moving = m > 0
            seg_pace = float(pace[b[k] : b[k + 1]][moving].mean()) if moving.any() else 0.0
            seg_info.append((e, k, seg_mode, seg_pace, int(b[k + 1] - b[k])))

    if target_pace is None:
        target_pace = {}
        for m in MOVING_MODES:
            rows = [(pace, length) for (_, _, mode, pace, length) in seg_info if mode == m and pace > 0]
            if rows:
                paces, weights = np.array(rows).T
                order = np.argsort(paces)
                cum = np.cumsum(weights[order])
                target_pace[MODE_NAMES[m]] = float(paces[order][np.searchsorted(cum, 0.5 * cum[-1])])

    speeds = [np.ones(len(b) - 1) for b in bounds_list]
    for e, k, mode, pace, _ in seg_info:
        name = MODE_NAMES[mode]
        if mode > 0 and pace > 0 and name in target_pace:
            speeds[e][k] = float(np.clip(target_pace[name] / pace, lo_s, hi_s))

    results = [_retime_segments(a, b, s, layout) for a, b, s in zip(arrays, bounds_list, speeds, strict=True)]
    before = pace_cv(arrays, layout, motion_eps)
    after = pace_cv([r.actions for r in results], layout, motion_eps)
    report = {
        name: {
            "cv_before": before[name]["cv"],
            "cv_after": after.get(name, {}).get("cv", float("nan")),
            "frames_before": before[name]["frames"],
            "frames_after": after.get(name, {}).get("frames", 0),
        }
        for name in before
    }
    return TempoNormalized(results, speeds, dict(target_pace), report)


def _retime_segments(actions: np.ndarray, bounds: np.ndarray, speeds: np.ndarray, layout: ActionLayout) -> Retimed:
    """Re-time each segment at its own speed: uniform steps inside a segment, the remainder carried across."""
    lengths = np.diff(bounds)
    ideal = np.cumsum(lengths / speeds)
    counts = np.empty(len(lengths), np.int64)
    produced = 0
    for k, y in enumerate(ideal):
        counts[k] = max(1, int(np.floor(y + 0.5)) - produced)
        produced += counts[k]
    seg = np.repeat(np.arange(len(lengths)), counts)
    within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    points = np.append(bounds[seg] + lengths[seg] * within / counts[seg], float(bounds[-1]))
    t = len(actions)
    lo = np.minimum(np.floor(points).astype(np.int64), t)
    weight = points - lo
    hi = np.minimum(lo + 1, t)
    starts = points[:-1]
    on_frame = np.isclose(starts, np.rint(starts), rtol=0, atol=1e-9)
    whole = on_frame & np.isclose(np.diff(points), 1.0, rtol=0, atol=1e-9)
    weight = np.where(np.isclose(weight, 0, rtol=0, atol=1e-9), 0.0, weight)
    out = apply_time_map(actions, layout, lo, hi, weight, np.minimum(lo[:-1], t - 1), whole)
    source = np.where(on_frame, np.rint(starts).astype(np.int64), -1)
    out_bounds = np.concatenate([[0], np.cumsum(counts)])
    overall = Fraction(int(t), len(out)) if len(out) else Fraction(1)
    return Retimed(out, on_frame, source, overall, float(overall), points, bounds, out_bounds)
