"""Which demos drive the arm into a joint limit, and how do they replay re-timed? (issue 15, Table 1)

    python tools/joint_limits.py DATASET [--replay REPLAY.json] [--margin 0.03] [--json OUT]

Each demo is replayed once at 1x (as ``tempovla replay`` starts it) and, per step, every arm joint within ``--margin``
rad of its range is counted. OSC_POSE controls the hand's six coordinates only: at a joint limit the seventh degree
of freedom is gone and the hand is pushed off its commanded path, by an amount that depends on the arm's redundant
posture, which itself drifts under another pace. With ``--replay`` (``tempovla replay --json --per-episode`` of the
same folder), the demos that touch a limit and those that never do are compared by their re-timed successes.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from tempovla.common import write_json_atomic
from tempovla.quiet import QUIET_ENV


def near_limit(q: np.ndarray, ranges: np.ndarray, margin: float) -> np.ndarray:
    """Bool per joint: ``q`` within ``margin`` of either end of its ``(lo, hi)`` range."""
    q = np.asarray(q, dtype=np.float64)
    return np.minimum(q - ranges[:, 0], ranges[:, 1] - q) < margin


def scan(env: Any, ep: Any, margin: float) -> list[int]:
    """Steps of the 1x replay of ``ep`` at which each arm joint is near a limit."""
    from tempovla.eval.replay import start_of

    m, d = env.sim.model, env.sim.data
    robot = env.raw.robots[0]
    idx = robot._ref_joint_pos_indexes
    ranges = np.asarray(m.jnt_range[[m.joint_name2id(n) for n in robot.robot_joints]])
    start, settle = start_of(ep)
    env.reset(start, settle_steps=settle)
    count = np.zeros(len(idx), int)
    for a in ep.actions:
        env.step(np.clip(a, -1.0, 1.0))
        count += near_limit(d.qpos[idx], ranges, margin)
    return count.tolist()


def compare(rows: list[dict], replay: dict) -> dict[str, Any]:
    """Re-timed successes (every speed but 1) of the demos that never come near a limit (``clear``) and of those
    that come near each joint's (``joint<k>``, 1-based like the Panda's joint names)."""
    ok: dict[tuple[str, str], list[bool]] = {}
    for e in replay["per_episode"]:
        if float(e["speed"]) != 1.0:
            ok.setdefault((e["file"], e["episode"]), []).append(bool(e["success"]))
    groups = {"clear": [r for r in rows if not any(r["steps"])]}
    for j in range(len(rows[0]["steps"]) if rows else 0):
        near = [r for r in rows if r["steps"][j]]
        if near:
            groups[f"joint{j + 1}"] = near
    out = {}
    for name, group in groups.items():
        runs = [s for r in group for s in ok.get((r["file"], r["episode"]), [])]
        out[name] = {"demos": len(group), "retimed": len(runs), "successes": int(sum(runs))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--replay", default=None, help="tempovla replay --json --per-episode output for this folder")
    ap.add_argument("--margin", type=float, default=0.03, help="rad from either end of a joint's range")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if not args.margin > 0:
        raise SystemExit(f"--margin must be > 0, got {args.margin}")
    os.environ.setdefault(QUIET_ENV, "1")
    from tempovla.eval.replay import iter_units
    from tempovla.sim.env import make_env

    rows = []
    for _, f, suite, task, eps in iter_units(args.dataset):
        env = make_env(suite, task)
        try:
            for ep in eps:
                steps = scan(env, ep, args.margin)
                rows.append({"file": f.name, "task": task, "episode": ep.name, "steps": steps})
                if any(steps):
                    print(f"{suite} task {task} {ep.name}: steps near a limit per joint {steps}", flush=True)
        finally:
            env.close()
    if not rows:
        raise SystemExit(f"no demonstrations read from {args.dataset!r}")
    result: dict[str, Any] = {"margin": args.margin, "demos": rows}
    print(f"{sum(any(r['steps']) for r in rows)} of {len(rows)} demos come within {args.margin} rad of a joint limit")
    if args.replay:
        result["retimed"] = compare(rows, json.loads(Path(args.replay).read_text()))
        for name, c in result["retimed"].items():
            rate = 100.0 * c["successes"] / c["retimed"] if c["retimed"] else float("nan")
            print(f"{name}: {c['demos']} demos, re-timed replays {c['successes']}/{c['retimed']} ({rate:.1f}%)")
    if args.json:
        write_json_atomic(args.json, result)


if __name__ == "__main__":
    main()
