"""Where does a re-timed replay of a multi-step demo first depart from its 1x replay, and in which object? (issue 15)

    python benchmarks/trace_replay_scene.py DATASET [--episodes N] [--speeds 0.75,1.25] [--json OUT]

``trace_replay.py`` follows the first object picked; a libero_10 demo does two things in a row (two objects into a
basket, a stove knob then a pot, a bowl into a drawer then the drawer shut). This trace replays each demo at 1x and
at each speed exactly as ``tempovla replay`` does (same start, settle steps, re-timing seeds
``[seed, file index, episode index, speed index]`` of the ``--speeds`` list given here, open-loop, then hold), records
per executed step the end effector, the finger opening, every object's position and every articulated joint, and
puts the re-timed steps on the source clock (``Retimed.time``). Per replay it prints:

* ``eef@``: the first source step where the hand is more than 1 cm from the 1x replay's hand, and the gripper event
  there (``g<k>``: after the k-th gripper switch of the source; ``c``/``o`` closed or open);
* ``obj@``: the first source step where any object is more than 1 cm from where it is in the 1x replay (the object
  named), and the same for a joint more than 0.02 (rad or m);
* the goal predicates that hold at the end (LIBERO's own predicate functions), so a lost second step shows as such;
* the hand's distance from the 1x replay's hand at each of the source's close commands (each grasp).

The speeds given must include 1 if the 1x replay's own outcome is wanted in the rows (the reference is always run).
"""

from __future__ import annotations

import argparse
import math
import os
from typing import Any

import numpy as np

from tempovla.common import parse_speeds, write_json_atomic
from tempovla.quiet import QUIET_ENV


def _joints(env: Any) -> list[tuple[str, int]]:
    """Hinge and slide joints of the scene outside the robot (drawers, doors, knobs)."""
    m = env.sim.model
    out = []
    for j in range(m.njnt):
        name = m.joint_id2name(j)
        if int(m.jnt_type[j]) in (2, 3) and name and not name.startswith(("robot", "gripper")):
            out.append((name, int(m.jnt_qposadr[j])))
    return out


def _run(env: Any, scene: Any, objs: list[str], joints: list[tuple[str, int]], start, settle, actions, budget):
    env.reset(start, settle_steps=settle)
    limit = env.action_limit() if hasattr(env, "action_limit") else 1.0
    eef, width, op, jq = [], [], [], []
    success = False

    def record() -> None:
        eef.append(env.eef_pose()[0])
        width.append(scene.gripper_width())
        op.append([scene.pos(o) for o in objs])
        jq.append([float(scene.d.qpos[a]) for _, a in joints])

    n = 0
    for a in actions[:budget]:
        env.step(np.clip(a, -limit, limit))
        n += 1
        record()
        if env.check_success():
            success = True
            break
    if not success:
        still = np.zeros(7)
        still[6] = actions[-1, 6]
        for _ in range(max(min(budget - n, 30), 0)):
            env.step(still)
            if env.check_success():
                success = True
                break
    return {
        "eef": np.array(eef),
        "width": np.array(width),
        "obj": np.array(op),
        "joint": np.array(jq).reshape(len(jq), len(joints)),
        "success": success,
    }


def _events(actions: np.ndarray) -> np.ndarray:
    """Source-step indices where the gripper command switches sign."""
    g = np.sign(actions[:, 6])
    return np.nonzero(np.diff(g) != 0)[0] + 1


def _where(step: float, events: np.ndarray, actions: np.ndarray) -> str:
    k = int(np.searchsorted(events, step, side="right"))
    i = min(int(step), len(actions) - 1)
    return f"g{k}{'c' if actions[i, 6] > 0 else 'o'}"


def trace(
    env: Any,
    ep: Any,
    file_index: int,
    ep_index: int,
    speeds: list[float],
    seed: int,
    suite: str,
    detail: int = 0,
) -> list[dict]:
    from tempovla.eval.replay import HOLD_STEPS, start_of
    from tempovla.expert.scene import Scene, goal_predicates
    from tempovla.retime import ActionLayout, retime, segment
    from tempovla.sim.env import MAX_STEPS

    layout = ActionLayout.preset("libero")
    scene = Scene(env)
    objs = list(env.raw.objects_dict)
    joints = _joints(env)
    goal = goal_predicates(env)
    start, settle = start_of(ep)
    src = ep.actions
    bounds = segment(src, layout)
    events = _events(src)
    ref = _run(env, scene, objs, joints, start, settle, src, max(MAX_STEPS[suite], len(src) + HOLD_STEPS))
    n_ref = len(ref["eef"])
    rows = []
    for k, s in enumerate(speeds):
        rng = np.random.default_rng([seed, file_index, ep_index, k])
        r = retime(src, s, layout, rng=rng, boundaries=bounds)
        budget = max(math.ceil(MAX_STEPS[suite] / s), len(r.actions) + math.ceil(HOLD_STEPS / s))
        tr = _run(env, scene, objs, joints, start, settle, r.actions, budget)
        holds = [bool(env.raw._eval_predicate(list(p))) for p in goal]
        n = len(tr["eef"])
        t_end = np.asarray(r.time[1 : n + 1])
        idx = np.clip(np.ceil(t_end).astype(int) - 1, 0, n_ref - 1)
        dev = np.linalg.norm(tr["eef"] - ref["eef"][idx], axis=1)
        odev = np.linalg.norm(tr["obj"] - ref["obj"][idx], axis=2)  # (n, objects)
        jdev = np.abs(tr["joint"] - ref["joint"][idx]) if len(joints) else np.zeros((n, 0))
        row: dict[str, Any] = {
            "file": ep.attrs.get("task_name", ""),
            "episode": ep.name,
            "speed": s,
            "success": tr["success"],
            "goal": [" ".join(p) for p in goal],
            "holds": holds,
            "source_steps": len(src),
            "events": events.tolist(),
        }
        far = np.nonzero(dev > 0.01)[0]
        row["eef_depart"] = float(t_end[far[0]]) if len(far) else None
        row["eef_depart_at"] = _where(t_end[far[0]], events, src) if len(far) else None
        ofar = np.argwhere(odev > 0.01)
        if len(ofar):
            j, o = ofar[0]
            row["obj_depart"] = float(t_end[j])
            row["obj_depart_at"] = _where(t_end[j], events, src)
            row["obj_depart_name"] = objs[o]
            row["obj_depart_eef_dev"] = float(dev[j])
        else:
            row["obj_depart"] = row["obj_depart_at"] = row["obj_depart_name"] = row["obj_depart_eef_dev"] = None
        jfar = np.argwhere(jdev > 0.02)
        if len(jfar):
            j, q = jfar[0]
            row["joint_depart"] = float(t_end[j])
            row["joint_depart_name"] = joints[q][0]
            row["joint_depart_at"] = _where(t_end[j], events, src)
        else:
            row["joint_depart"] = row["joint_depart_name"] = row["joint_depart_at"] = None
        row["max_obj_dev"] = {objs[o]: round(float(odev[:, o].max()), 4) for o in range(len(objs))} if n else {}
        # the hand's distance from the 1x replay's hand where the source closes the gripper (each grasp)
        closes = [int(e) for e in events if src[e, 6] > 0]
        row["close_offset_cm"] = [
            round(float(dev[min(int(np.searchsorted(t_end, c)), n - 1)]) * 100, 2) for c in closes if n
        ]
        if detail:
            # the hand's offset from the 1x replay, per axis, every `detail` source steps (on the source clock)
            marks = []
            for t in range(0, int(t_end[-1]) if n else 0, detail):
                j = int(np.searchsorted(t_end, t))
                if j < n:
                    d = tr["eef"][j] - ref["eef"][idx[j]]
                    marks.append([t, _where(t, events, src), *np.round(d * 100, 2).tolist()])
            row["eef_offset_cm"] = marks
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--episodes", type=int, default=None, help="per file")
    ap.add_argument("--speeds", default="0.75,1,1.25", help="as given to tempovla replay (the seeds follow the list)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--files", default=None, help="file indices of the folder to trace, e.g. 0,3 (default: all)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--detail", type=int, default=0, help="print the hand's offset from 1x every N source steps")
    args = ap.parse_args()
    os.environ.setdefault(QUIET_ENV, "1")
    from tempovla.eval.replay import iter_units
    from tempovla.sim.controller import make_controlled_env

    speeds = list(parse_speeds(args.speeds))
    pick = {int(x) for x in args.files.split(",")} if args.files else None
    rows: list[dict] = []
    offsets: dict[int, int] = {}  # episodes of a file already traced: a LeRobot folder holds several tasks
    for fi, _, suite, task, eps in iter_units(args.dataset, args.episodes, pick):
        off = offsets.get(fi, 0)
        env = make_controlled_env(suite, task, "default")
        try:
            for ei, ep in enumerate(eps, start=off):
                for row in trace(env, ep, fi, ei, speeds, args.seed, suite, args.detail):
                    row["file_index"] = fi
                    rows.append(row)
                    print(
                        f"f{fi} {ep.name:7s} {row['speed']:>4}x {'ok ' if row['success'] else 'FAIL'} "
                        f"holds={''.join('1' if h else '0' for h in row['holds'])} "
                        f"eef@{row['eef_depart']} {row['eef_depart_at']} "
                        f"obj@{row['obj_depart']} {row['obj_depart_at']} {row['obj_depart_name']} "
                        f"(hand off {row['obj_depart_eef_dev']}) "
                        f"joint@{row['joint_depart']} {row['joint_depart_name']} | events {row['events']} "
                        f"hand off at closes (cm) {row['close_offset_cm']}",
                        flush=True,
                    )
                    for m in row.get("eef_offset_cm", []):
                        print(f"    src {m[0]:4d} {m[1]:4s} hand - 1x (cm):", *(f"{v:+6.2f}" for v in m[2:]))
        finally:
            env.close()
        offsets[fi] = off + len(eps)
    if args.json:
        write_json_atomic(args.json, rows)


if __name__ == "__main__":
    main()
