"""Dataset statistics: the data columns of the paper's Table 1, for any dataset."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tempovla.retime.core import motion_error, retime, speed_fraction, validate_actions
from tempovla.retime.layout import ActionLayout
from tempovla.retime.segment import segment
from tempovla.retime.tempo import normalize_tempo


def dataset_stats(
    episodes: Sequence[np.ndarray],
    layout: ActionLayout,
    speeds: Sequence[float],
    *,
    mode: str = "exact",
    seed: int = 0,
    tempo: bool = True,
) -> dict:
    """Segmentation and re-timing statistics of a dataset.

    Args:
        episodes: ``(T_i, D)`` action arrays.
        layout: what each column means.
        speeds: the speeds to re-time to.
        mode: ``"exact"`` or ``"paper"``.
        seed: seeds the chunk-start offsets.
        tempo: also report the pace spread before and after tempo normalization.

    Returns:
        ``{"episodes", "frames", "mean_episode_length", "segments_per_demo", "mean_segment_length", "mode", "seed",
        "speeds": [{"speed", "speed_used", "data_ratio", "motion_error", "valid_fraction"}, ...], "tempo": {...}}``.
        ``data_ratio`` is total source frames over total re-timed frames; ``motion_error`` the largest absolute
        difference of any segment's integrated translation / rotation, over all demonstrations.
    """
    arrays = [validate_actions(a, layout, f"episode {i}") for i, a in enumerate(episodes)]
    if not arrays:
        raise ValueError("dataset holds no episodes")
    bounds = [segment(a, layout) for a in arrays]
    seg_lengths = np.concatenate([np.diff(b) for b in bounds])
    frames = int(sum(len(a) for a in arrays))
    rng = np.random.default_rng(seed)
    rows = []
    for s in speeds:
        frac = speed_fraction(s)
        out_frames = valid = 0
        err = 0.0
        for a, b in zip(arrays, bounds, strict=True):
            r = retime(a, frac, layout, rng=rng, mode=mode, boundaries=b, validate=False)
            out_frames += len(r.actions)
            valid += int(r.valid.sum())
            err = max(err, motion_error(a, r, layout))
        rows.append(
            {
                "speed": float(s),
                "speed_used": f"{frac.numerator}/{frac.denominator}",
                "data_ratio": frames / out_frames,
                "motion_error": err,
                "valid_fraction": valid / out_frames,
            }
        )
    out = {
        "episodes": len(arrays),
        "frames": frames,
        "mean_episode_length": frames / len(arrays),
        "segments_per_demo": float(np.mean([len(b) - 1 for b in bounds])),
        "mean_segment_length": float(seg_lengths.mean()),
        "layout": layout.name,
        "mode": mode,
        "seed": seed,
        "speeds": rows,
    }
    if tempo:
        norm = normalize_tempo(arrays, layout, boundaries=bounds)
        out["tempo"] = {"target_pace": norm.target_pace, "pace_cv": norm.report}
    return out


def format_stats(stats: dict) -> str:
    """A readable table of :func:`dataset_stats`' result."""
    lines = [
        f"{stats['episodes']} demos, {stats['frames']} frames (mean {stats['mean_episode_length']:.1f}), "
        f"layout {stats['layout']}, mode {stats['mode']}, seed {stats['seed']}",
        f"segments per demo {stats['segments_per_demo']:.2f}, mean segment length {stats['mean_segment_length']:.1f}",
        "",
        f"{'speed':>6} {'used':>6} {'data ratio':>11} {'gap':>7} {'motion err':>11} {'valid':>6}",
    ]
    for row in stats["speeds"]:
        gap = row["data_ratio"] - row["speed"]
        lines.append(
            f"{row['speed']:>6g} {row['speed_used']:>6} {row['data_ratio']:>11.4f} {gap:>+7.3f} "
            f"{row['motion_error']:>11.2e} {row['valid_fraction']:>6.2f}"
        )
    if "tempo" in stats:
        lines += ["", "pace spread (coefficient of variation of per-step motion), before -> after tempo normalization:"]
        for name, row in stats["tempo"]["pace_cv"].items():
            lines.append(
                f"  {name:<17} {row['cv_before']:.3f} -> {row['cv_after']:.3f}  ({row['frames_before']} frames)"
            )
    return "\n".join(lines)
