"""Trace the microwave insert of libero_10 task 9 attempt by attempt: how far the held mug is tilted when the fingers
open, a few steps later, when the door's swing begins, and at the end, with where its centre is.

The placements and paces are those of ``tempovla generate --suite libero_10 --tasks 9 --seed SEED`` (attempt ``a``
starts from ``placement_seed(SEED, 9, a)`` with ``episode_rng(SEED, 9, a)``), so each line belongs to the same
attempt of such a run. The tilt is the angle between the mug's own up axis and the world's vertical, in degrees; the
centre is the mug body's position (LIBERO's ``in`` wants its y past the heating region's near edge, 0.2765).

Usage:  python benchmarks/trace_insert.py --seed 31 --attempts 0-11 [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

MUG = "white_yellow_mug_1"
TASK = 9
AFTER_OPEN = 6  # steps after the fingers are told to open: the fingers are apart, the hand has not moved yet


def parse_attempts(text: str) -> list[int]:
    """``"0-11"`` or ``"0,3,5"`` (or both, comma-separated) -> sorted attempt indices."""
    out: set[int] = set()
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            first, last = int(lo), int(hi or lo)
            if first < 0 or last < first:
                raise ValueError
            out.update(range(first, last + 1))
    except ValueError:
        raise SystemExit(f"--attempts: not an attempt list: {text!r} (say 0-11 or 0,3,5)") from None
    return sorted(out)


def tilt_deg(quat_wxyz: np.ndarray) -> float:
    """Angle between a body's up axis and the world's vertical, from its quaternion (w, x, y, z)."""
    _, x, y, _ = quat_wxyz
    up_z = 1.0 - 2.0 * (x * x + y * y)
    return float(np.degrees(np.arccos(np.clip(up_z, -1.0, 1.0))))


@contextmanager
def watching_steps(on_step: Any) -> Iterator[None]:
    """Call ``on_step(expert, action)`` after every recorded expert step, for the duration of the block."""
    from tempovla.expert import primitives

    original = primitives.Expert._act

    def act(self: Any, action: np.ndarray) -> None:
        original(self, action)
        on_step(self, action)

    primitives.Expert._act = act  # type: ignore[method-assign]
    try:
        yield
    finally:
        primitives.Expert._act = original  # type: ignore[method-assign]


def trace_attempt(env: Any, seed: int, attempt: int) -> dict[str, Any]:
    """Run one attempt of the expert and return the mug's pose at the release and after it."""
    from tempovla.expert.generate import EXPERT_MAX_STEPS, episode_rng, placement_seed
    from tempovla.expert.geometry import GRIP_OPEN
    from tempovla.expert.run import run_expert

    body = env.raw.obj_body_id[MUG]

    def mug() -> dict[str, Any]:
        return {
            "tilt": round(tilt_deg(np.asarray(env.sim.data.body_xquat[body])), 1),
            "centre": [round(float(v), 3) for v in env.sim.data.body_xpos[body]],
        }

    events: dict[str, Any] = {}

    def on_step(expert: Any, action: np.ndarray) -> None:
        t = len(expert.rec.actions)
        frames = {f.name for f in traceback.extract_stack(limit=10)}
        if "insert" in frames and "pick" not in frames:
            held = expert.scene.gripper_width() < 0.03
            if "open" not in events and held and action[6] == GRIP_OPEN:
                events["open"] = {"step": t, **mug()}
            if "open" in events and "after_open" not in events and t >= events["open"]["step"] + AFTER_OPEN:
                events["after_open"] = {"step": t, **mug()}
        if "swing" in frames and "swing" not in events:
            events["swing"] = {"step": t, **mug()}

    start = env.sample_init_state(placement_seed(seed, TASK, attempt))
    with watching_steps(on_step):
        result = run_expert(env, start, episode_rng(seed, TASK, attempt), max_steps=EXPERT_MAX_STEPS["libero_10"])
    return {"attempt": attempt, "success": result.success, "steps": len(result.actions), **events, "end": mug()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=31)
    ap.add_argument("--attempts", default="0-11")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = ap.parse_args()
    if args.seed < 0:
        raise SystemExit(f"--seed must be >= 0 (numpy seeds are), got {args.seed}")
    attempts = parse_attempts(args.attempts)

    from tempovla.sim.env import make_env

    env = make_env("libero_10", TASK, images=False)
    rows = []
    try:
        print(
            f"{'attempt':>7}  {'kept':>4}  {'tilt at open':>12}  {'+6 steps':>8}  {'at swing':>8}  {'end':>5}"
            "  end centre y"
        )
        for a in attempts:
            row = trace_attempt(env, args.seed, a)
            rows.append(row)

            def tilt(key: str, row: dict[str, Any] = row) -> str:
                return f"{row[key]['tilt']:.0f}" if key in row else "-"

            print(
                f"{a:>7}  {'yes' if row['success'] else 'no':>4}  {tilt('open'):>12}  {tilt('after_open'):>8}  "
                f"{tilt('swing'):>8}  {tilt('end'):>5}  {row['end']['centre'][1]:.3f}",
                flush=True,
            )
    finally:
        env.close()
    if args.json is not None:
        from tempovla.common import atomic_path

        with atomic_path(args.json) as tmp:
            Path(tmp).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
