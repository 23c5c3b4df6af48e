"""Where does a re-timed open-loop replay first depart from its 1x replay? (issue 15, item 3)

    python benchmarks/trace_replay.py DATASET [--episodes N] [--speeds 1.5,2] [--json OUT]

For every demonstration of the dataset (an HDF5 file or a folder of them), replay it at 1x and at each speed with
``tempovla.eval.replay.replay_actions``'s protocol (same start, same settle steps, open-loop, then hold), recording
per executed step the end-effector position, the finger opening and the pose of the object being picked. Re-timed
steps are put on the source clock (``Retimed.time``), so the two replays can be compared at the same point of the
demonstration. Per replay it reports:

* ``depart``: the first source step where the end effector is more than 1 cm from where the 1x replay had it, and the
  phase there (``approach`` before the first close command, ``grasp`` from the close command until the object is
  2 cm up in the 1x replay, ``carry`` until the open command, ``release`` after it);
* at the grasp: the finger opening when the lift starts (first step after the close command that commands upward
  motion), the end effector's horizontal offset from the 1x replay at the close command, and how many steps the
  re-timed demo gave the fingers between the close command and the lift;
* the outcome: ``ok``, ``no_lift`` (the object never rose 4 cm while the gripper was closed), ``dropped`` (it rose
  and fell back before the open command), ``missed`` (it was released but the goal does not hold), with the object's
  horizontal distance from where the 1x replay released it;
* the clipped translation components (|a| > 1) per phase: motion the controller never sees.

The point is to tell physics (the controller's lag, the fingers' closing time, clipping at 1) from the demonstrations'
own fragility (a grasp the 1x demo only got by a correction against the lag). Nothing here changes the replay.
"""

from __future__ import annotations

import argparse
import math
import os
from typing import Any

import numpy as np

from tempovla.common import parse_speeds, write_json_atomic
from tempovla.quiet import QUIET_ENV


def _trace(env: Any, scene: Any, obj: str, start: np.ndarray, settle: int, actions: np.ndarray, budget: int) -> dict:
    """Open-loop replay (as ``replay_actions``) that records eef position, finger opening and object position."""
    env.reset(start, settle_steps=settle)
    limit = env.action_limit() if hasattr(env, "action_limit") else 1.0  # a wider controller preset clips later
    eef, width, objp = [], [], []
    success = False
    for a in actions[:budget]:
        env.step(np.clip(a, -limit, limit))
        eef.append(env.eef_pose()[0])
        width.append(scene.gripper_width())
        objp.append(scene.pos(obj))
        if env.check_success():
            success = True
            break
    n_act = len(eef)
    if not success:
        still = np.zeros(7)
        still[6] = actions[-1, 6]
        for _ in range(min(budget - n_act, 30)):
            env.step(still)
            if env.check_success():
                success = True
                break
    return {"eef": np.array(eef), "width": np.array(width), "obj": np.array(objp), "success": success}


def _phase_marks(actions: np.ndarray, obj_z: np.ndarray) -> dict[str, int]:
    """Source-step marks of one demo: first close command, lift (object 2 cm up), open command (after the close)."""
    g = actions[:, 6]
    close = int(np.argmax(g > 0)) if (g > 0).any() else len(g)
    after = np.nonzero((g < 0) & (np.arange(len(g)) > close))[0]
    opened = int(after[0]) if len(after) else len(g)
    up = np.nonzero(obj_z[close:opened] > obj_z[close] + 0.02)[0] if close < len(obj_z) else []
    lift = close + int(up[0]) if len(up) else opened
    return {"close": close, "lift": lift, "open": opened}


def _phase(step: float, marks: dict[str, int]) -> str:
    if step < marks["close"]:
        return "approach"
    if step < marks["lift"]:
        return "grasp"
    if step < marks["open"]:
        return "carry"
    return "release"


def trace_episode(env: Any, ep: Any, obj: str, speeds: list[float], seed: int, suite: str) -> list[dict]:
    from tempovla.eval.replay import HOLD_STEPS, start_of
    from tempovla.expert.scene import Scene
    from tempovla.retime import ActionLayout, retime, segment
    from tempovla.sim.env import MAX_STEPS

    layout = ActionLayout.preset("libero")
    scene = Scene(env)
    start, settle = start_of(ep)
    bounds = segment(ep.actions, layout)
    src = ep.actions
    ref = _trace(env, scene, obj, start, settle, src, max(MAX_STEPS[suite], len(src) + HOLD_STEPS))
    n_ref = len(ref["eef"])
    marks = _phase_marks(src[:n_ref], ref["obj"][:, 2])
    ref_release_xy = ref["obj"][min(marks["open"], n_ref - 1), :2]
    out = []
    for k, s in enumerate(speeds):
        r = retime(src, s, layout, rng=np.random.default_rng([seed, k]), boundaries=bounds)
        budget = max(math.ceil(MAX_STEPS[suite] / s), len(r.actions) + math.ceil(HOLD_STEPS / s))
        tr = _trace(env, scene, obj, start, settle, r.actions, budget)
        n = len(tr["eef"])
        # output step j ends at source time r.time[j + 1]: compare with the 1x replay after source step ceil(t) - 1
        t_end = np.asarray(r.time[1 : n + 1])
        ref_idx = np.clip(np.ceil(t_end).astype(int) - 1, 0, n_ref - 1)
        dev = np.linalg.norm(tr["eef"] - ref["eef"][ref_idx], axis=1)
        far = np.nonzero(dev > 0.01)[0]
        depart = float(t_end[far[0]]) if len(far) else None
        g = r.actions[:n, 6]
        close_j = int(np.argmax(g > 0)) if (g[:n] > 0).any() else n
        lift_cmd = np.nonzero((np.arange(n) > close_j) & (r.actions[:n, 2] > 0.1))[0]
        lift_j = int(lift_cmd[0]) if len(lift_cmd) else n
        open_after = np.nonzero((g < 0) & (np.arange(n) > close_j))[0]
        open_j = int(open_after[0]) if len(open_after) else n
        z = tr["obj"][:, 2]
        z0 = z[min(close_j, n - 1)]
        held = z[close_j:open_j] if close_j < open_j else np.zeros(0)
        if tr["success"]:
            outcome = "ok"
        elif not len(held) or held.max() < z0 + 0.04:
            outcome = "no_lift"
        elif held[-1] < z0 + 0.02:
            outcome = "dropped"
        else:
            outcome = "missed"
        clip = np.abs(r.actions[:n, :3]) > (env.action_limit() if hasattr(env, "action_limit") else 1.0)
        phases = [_phase(t, marks) for t in np.asarray(r.time[:n])]
        clipped = {p: int(clip[[q == p for q in phases]].sum()) for p in ("approach", "grasp", "carry", "release")}
        out.append(
            {
                "episode": ep.name,
                "speed": s,
                "success": tr["success"],
                "outcome": outcome,
                "depart_source_step": depart,
                "depart_phase": _phase(depart, marks) if depart is not None else None,
                "source_marks": marks,
                "close_offset_xy": float(
                    np.linalg.norm(tr["eef"][min(close_j, n - 1), :2] - ref["eef"][min(marks["close"], n_ref - 1), :2])
                )
                if close_j < n
                else None,
                "finger_steps_before_lift": lift_j - close_j,
                "source_finger_steps": None,
                "width_at_lift": float(tr["width"][min(lift_j, n - 1)]),
                "ref_width_at_lift": None,
                "release_offset_xy": float(np.linalg.norm(tr["obj"][min(open_j, n - 1), :2] - ref_release_xy)),
                "clipped_trans": clipped,
                "max_dev_m": float(dev.max()) if len(dev) else 0.0,
            }
        )
    # the 1x demo's own grasp: how long its fingers had, and their opening when it started lifting
    src_lift = np.nonzero((np.arange(n_ref) > marks["close"]) & (src[:n_ref, 2] > 0.1))[0]
    sl = int(src_lift[0]) if len(src_lift) else n_ref - 1
    for row in out:
        row["source_finger_steps"] = sl - marks["close"]
        row["ref_width_at_lift"] = float(ref["width"][sl])
    return out, ref["success"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--episodes", type=int, default=None, help="per file")
    ap.add_argument("--speeds", default="1.25,1.5,2")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="write the per-replay rows here")
    ap.add_argument("--controller", default="default", help="execution-side preset (tempovla.sim.controller)")
    args = ap.parse_args()
    os.environ.setdefault(QUIET_ENV, "1")  # LIBERO's [info] lines would land in the printed table
    from tempovla.eval.replay import iter_units
    from tempovla.expert.scene import goal_predicates
    from tempovla.sim.controller import make_controlled_env

    speeds = list(parse_speeds(args.speeds))
    rows: list[dict] = []
    for _, f, suite, task, eps in iter_units(args.dataset, args.episodes):
        env = make_controlled_env(suite, task, args.controller)
        obj = goal_predicates(env)[0][1]
        try:
            for ep in eps:
                r, ok1 = trace_episode(env, ep, obj, speeds, args.seed, suite)
                for row in r:
                    row.update({"file": f.name, "ref_success": ok1})
                    rows.append(row)
                    print(
                        f"{f.name[:22]} {ep.name:8s} {row['speed']:>4}x {row['outcome']:8s} "
                        f"depart@{row['depart_source_step']} ({row['depart_phase']}) "
                        f"close_off={row['close_offset_xy']:.4f} fingers {row['finger_steps_before_lift']}"
                        f"/{row['source_finger_steps']} w_lift={row['width_at_lift']:.3f}"
                        f"/{row['ref_width_at_lift']:.3f} rel_off={row['release_offset_xy']:.3f} "
                        f"clip={row['clipped_trans']}",
                        flush=True,
                    )
        finally:
            env.close()
    print()
    for s in speeds:
        sel = [r for r in rows if r["speed"] == s and r["ref_success"]]
        outc = {k: sum(r["outcome"] == k for r in sel) for k in ("ok", "no_lift", "dropped", "missed")}
        ph = {k: sum(r["depart_phase"] == k for r in sel) for k in ("approach", "grasp", "carry", "release", None)}
        print(f"{s}x: {len(sel)} replays (1x ok) outcomes {outc} first departure by phase {ph}")
    if args.json:
        write_json_atomic(args.json, rows)


if __name__ == "__main__":
    main()
