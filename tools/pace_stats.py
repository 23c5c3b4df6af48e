"""Pace statistics of generated LIBERO demos beside robosuite's real teleop demos and the LIBERO targets.

    python tools/pace_stats.py DATASET [DATASET ...] [--json]

Prints a markdown table (the one in docs/testbed.md): segments per demo and mean segment length (tempovla.retime.segment
with its defaults), episode length, per-step speed CV, idle fraction, pause length, per-dim action std and percentiles
with idle frames dropped.
"""

from __future__ import annotations

import argparse
import json

from tempovla.expert.pace import LIBERO_TARGETS, pace_stats, teleop_actions

ROWS = [
    ("segments_per_demo", "segments / demo", "{:.2f}"),
    ("segment_length", "mean segment length", "{:.1f}"),
    ("episode_length", "episode length (steps)", "{:.1f}"),
    ("speed_cv", "per-step speed CV (moving frames)", "{:.2f}"),
    ("idle_fraction", "idle fraction", "{:.2f}"),
    ("pause_length", "mean pause (steps)", "{:.1f}"),
    ("std_x", "std dx", "{:.3f}"),
    ("std_y", "std dy", "{:.3f}"),
    ("std_z", "std dz", "{:.3f}"),
    ("std_rx", "std rx", "{:.3f}"),
    ("std_ry", "std ry", "{:.3f}"),
    ("std_rz", "std rz", "{:.3f}"),
    ("trans_p1", "translation p1", "{:.2f}"),
    ("trans_p99", "translation p99", "{:.2f}"),
    ("rot_p1", "rotation p1", "{:.3f}"),
    ("rot_p99", "rotation p99", "{:.3f}"),
]


def _target(key: str) -> str:
    t = LIBERO_TARGETS.get(key)
    if t is None:
        return {"speed_cv": "within teleop range", "rot_p1": ">= -0.37", "rot_p99": "<= 0.37"}.get(key, "")
    return f"[{t[0]:g}, {t[1]:g}]" if isinstance(t, tuple) else f"~{t:g}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("datasets", nargs="+")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    from tempovla.data import read_episodes

    columns: dict[str, dict[str, float]] = {}
    for d in args.datasets:
        columns[f"generated {d}"] = pace_stats([e.actions for e in read_episodes(d, load_obs=False)])
    columns["teleop handover (14 arm streams)"] = pace_stats(teleop_actions("handover"))
    columns["teleop wipe (1)"] = pace_stats(teleop_actions("wipe"))
    if args.json:
        print(json.dumps(columns, indent=1))
        return
    names = list(columns)
    print("| statistic | target (LIBERO) | " + " | ".join(names) + " |")
    print("|---|---|" + "---:|" * len(names))
    print("| episodes | | " + " | ".join(f"{columns[n]['episodes']:.0f}" for n in names) + " |")
    for key, label, fmt in ROWS:
        print(f"| {label} | {_target(key)} | " + " | ".join(fmt.format(columns[n][key]) for n in names) + " |")


if __name__ == "__main__":
    main()
