"""Is LIBERO's OSC controller linear enough for an open-loop re-timed replay? (issue 15, item 3)

    python tools/osc_linearity.py [--suite libero_object] [--task 4]

An open-loop replay at speed s sends about s times each 1x command in 1/s of the steps. If the controller's realised
displacement is linear in the command, the hand ends where the 1x replay ended (the sum of the commands is kept). This
drives the hand from a fresh placement (seed 0, LIBERO's 10 settle steps) with a constant translation along -y, once
as ``n`` steps of ``a`` and once as ``n / 2`` steps of ``2 a`` (what a 2x re-timing makes of it), with and without a
concurrent wrist turn about z, then 30 still steps, and prints the realised displacement of each pair.

``--rotation`` measures the wrist alone the same way: a turn about each world axis commanded as 40 steps at 0.2
(the pace's ``rot_max``) or 24 at 0.35 (``rot_max_reorient``), against the 2x copy (half the steps at twice the
command), and prints the realised turn of each after the still steps, and the hand's drift.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from tempovla.quiet import QUIET_ENV


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", default="libero_object")
    ap.add_argument("--task", type=int, default=4)
    ap.add_argument("--rotation", action="store_true", help="the wrist turn alone, no translation")
    args = ap.parse_args()
    os.environ.setdefault(QUIET_ENV, "1")  # LIBERO's [info] lines would land in the printed table
    from tempovla.sim.env import SETTLE_STEPS, make_env

    env = make_env(args.suite, args.task)
    start = env.sample_init_state(0)

    def drive(action: list[float] | np.ndarray, steps: int) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """The hand's pose (position, rotation) at the start and after ``steps`` of ``action`` and 30 still steps."""
        env.reset(start, settle_steps=SETTLE_STEPS)
        before = env.eef_pose()
        for _ in range(steps):
            env.step(np.asarray(action))
        for _ in range(30):  # let the controller bring the hand to rest
            env.step(np.array([0.0] * 6 + [-1.0]))
        return before, env.eef_pose()

    def moved(action: list[float], steps: int) -> np.ndarray:
        (p0, _), (p1, _) = drive(action, steps)
        return (p1 - p0) * 100.0

    if args.rotation:
        from tempovla.expert.geometry import rotvec_of

        def turned(axis: int, a: float, steps: int) -> tuple[float, float]:
            action = np.array([0.0] * 6 + [-1.0])
            action[3 + axis] = a
            (p0, r0), (p1, r1) = drive(action, steps)
            return float(np.linalg.norm(rotvec_of(r1 @ r0.T))), float(np.linalg.norm(p1 - p0)) * 100.0

        print("| axis | command | steps | realised turn (rad) | hand drift (cm) | 2x copy's turn against 1x |")
        print("|---|---:|---:|---:|---:|---:|")
        try:
            for axis in range(3):
                for a, n in ((0.2, 40), (0.35, 24)):
                    half, name = n // 2, "xyz"[axis]
                    one, drift1 = turned(axis, a, n)
                    two, drift2 = turned(axis, 2 * a, half)
                    print(f"| {name} | {a:.2f} | {n} | {one:.3f} | {drift1:.2f} | |")
                    print(f"| {name} | {2 * a:.2f} | {half} | {two:.3f} | {drift2:.2f} | {two / one - 1:+.1%} |")
        finally:
            env.close()
        return

    print("| translation y | wrist turn rz | steps | realised dx, dy, dz (cm) | 2x pair: lost along y (cm) |")
    print("|---:|---:|---:|---|---:|")
    try:
        for rz in (0.0, 0.1, 0.2, 0.35):
            one = moved([0.0, -0.5, 0.0, 0.0, 0.0, rz, -1.0], 40)
            two = moved([0.0, -1.0, 0.0, 0.0, 0.0, 2 * rz, -1.0], 20)
            print(f"| -0.5 | {rz:.2f} | 40 | {np.round(one, 2).tolist()} | |")
            print(f"| -1.0 | {2 * rz:.2f} | 20 | {np.round(two, 2).tolist()} | {abs(one[1]) - abs(two[1]):+.2f} |")
    finally:
        env.close()


if __name__ == "__main__":
    main()
