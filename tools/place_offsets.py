"""How far from the place's centre the demonstrations set the object down: the margin a policy imitating them has.

LIBERO's ``On A B`` holds when A touches B, is not below it, and their centres lie within 3 cm in the table's
plane. For each HDF5 file of a dataset (LIBERO's layout, as ``tempovla generate`` writes it), this reads the last
step's positions of ``--object`` and ``--place`` from every demo and prints the distance between them in that plane:
per file the median and the largest, then over all demos the median, the 90th percentile and the largest, the
mean offset in x and y (a bias has a direction), and how far the hand holds the object from its centre (a bowl held
by its rim hangs a few centimetres from the fingers).

Usage:  python tools/place_offsets.py DATA_DIR [--object akita_black_bowl_1] [--place plate_1]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def final_offsets(path: Path, obj: str, place: str) -> list[np.ndarray]:
    """Per demo of one file, at its last step and in the table's plane (x, y): ``obj``'s position minus ``place``'s,
    and the hand's minus ``obj``'s, as one row ``[dx, dy, hand_dx, hand_dy]``."""
    import h5py

    with h5py.File(path, "r") as f:
        offsets = []
        for name, demo in f["data"].items():
            obs = demo["obs"]
            for key in (f"{obj}_pos", f"{place}_pos", "robot0_eef_pos"):
                if key not in obs:
                    raise SystemExit(f"{path.name} {name}: no {key} (it holds {', '.join(sorted(obs)[:8])}, ...)")
            held = np.asarray(obs[f"{obj}_pos"][-1][:2], dtype=np.float64)
            offsets.append(np.concatenate([held - obs[f"{place}_pos"][-1][:2], obs["robot0_eef_pos"][-1][:2] - held]))
    if not offsets:
        raise SystemExit(f"{path}: no demos under data/")
    return offsets


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path, help="a folder of HDF5 demonstrations, or one file")
    ap.add_argument("--object", default="akita_black_bowl_1", help="the object set down")
    ap.add_argument("--place", default="plate_1", help="what it is set on")
    args = ap.parse_args()
    files = sorted(args.data.glob("*.hdf5")) if args.data.is_dir() else [args.data]
    if not files or not all(f.is_file() for f in files):
        raise SystemExit(f"{args.data}: no HDF5 demonstrations")
    every: list[np.ndarray] = []
    for path in files:
        offsets = final_offsets(path, args.object, args.place)
        every += offsets
        dist = np.linalg.norm(np.asarray(offsets)[:, :2], axis=1)
        print(f"{path.name[:60]}: {len(offsets)} demos, median {np.median(dist):.3f} m, largest {dist.max():.3f}")
    rows = np.asarray(every)
    xy, hand = rows[:, :2], rows[:, 2:]
    dist = np.linalg.norm(xy, axis=1)
    q = np.percentile(dist, [50, 90])
    print(f"all {len(every)} demos: median {q[0]:.3f} m, 90th percentile {q[1]:.3f}, largest {dist.max():.3f}")
    mean, std = xy.mean(axis=0), xy.std(axis=0)
    print(f"mean offset x {mean[0]:+.3f} y {mean[1]:+.3f} m (std {std[0]:.3f}, {std[1]:.3f})")
    reach = np.linalg.norm(hand, axis=1)
    print(
        f"the hand from the object's centre: x {hand[:, 0].mean():+.3f} y {hand[:, 1].mean():+.3f} m on average, "
        f"{reach.min():.3f}-{reach.max():.3f} m apart"
    )


if __name__ == "__main__":
    main()
