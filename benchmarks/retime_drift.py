"""Which segments of a demo carry a re-timed replay off its 1x path, and by how much? (issue 15, Table 1)

    python benchmarks/retime_drift.py DATASET [--episodes N] [--files 0,3] [--speeds 0.5,0.75,1.25,2] [--json OUT]
    python benchmarks/retime_drift.py --pace-check     # the free hand: one commanded motion at four paces

``trace_replay_scene.py`` follows a whole re-timed replay and sees the drift it has gathered by each grasp. This one
splits that drift into segments. Each demo is replayed once at 1x, with the simulator's state (and the gripper's
command integrator, which robosuite keeps outside it) saved at every segment boundary (:func:`tempovla.retime.segment`,
the cut the re-timing uses). Then, from each saved state, the segment is executed alone at 1x and re-timed to each
speed (the same core, the segment as its own single segment), each followed by the same still hold
(``--hold`` steps, zero motion, the segment's last gripper command) so the arm settles; the hand's final position of
each re-timed copy minus that of the 1x copy is that segment's re-timing error. An open-loop replay's drift is, to
first order, the sum of these errors (a later segment starts where the earlier ones left the hand).

Each segment is classed by what the arm does in it at 1x:

* ``open`` / ``held``: the gripper's command in the segment (closed means whatever is in the fingers is carried);
* ``blocked``: the hand realises under half of what the free hand would (:data:`FREE_GAIN` of the commanded
  translation, over 1 cm asked): it pushes into a contact;
* ``still``, ``move`` (translation and/or rotation): the motion mode of most of its frames.

Printed: per class, the segments, their mean length, the mean |error| (cm) per speed and the mean signed error per
axis; per demo, the summed errors against the 1x path. Nothing here changes a replay; it is a measurement.

``--pace-check`` asks the free hand (libero_10 task 0, initial state 0, after LIBERO's settle steps) for the same 50 cm
in x, then in z, at 1, 0.5, 0.25 and 0.125 per step (10 to 80 steps) plus a 20-step hold: in a linear controller the
four would end at the same place, whatever the pace; what they realise, and how it changes with the pace, is
the controller's own share of a re-timed replay's drift (no object, no contact).
"""

from __future__ import annotations

import argparse
import os
from collections import defaultdict
from typing import Any

import numpy as np

from tempovla.common import parse_speeds, write_json_atomic
from tempovla.quiet import QUIET_ENV

POS_SCALE = 0.05  # m per unit translation action (robosuite OSC_POSE)
#: Realised over commanded translation of the free hand at LIBERO's 20 Hz with robosuite's default OSC_POSE gains
#: (kp 150, critically damped): 13.3 cm for 20 steps at 0.5 in x from libero_10 task 0's first initial state plus a
#: 20-step hold, 26% of the 50 cm the actions ask (the goal is reset from the hand's pose every step).
FREE_GAIN = 0.27


def _state_spec() -> int:
    import mujoco

    # qpos/qvel alone (what robosuite's flattened state holds) is not enough to branch a run: the solver's warm start
    # and the actuators' ctrl carry over, and two copies of the same command from the same qpos/qvel then end
    # centimetres apart. The full physics state with both is bit for bit repeatable.
    s = mujoco.mjtState
    return s.mjSTATE_FULLPHYSICS.value | s.mjSTATE_WARMSTART.value | s.mjSTATE_CTRL.value


def _snapshot(env: Any) -> tuple[np.ndarray, np.ndarray]:
    import mujoco

    m, d = env.sim.model._model, env.sim.data._data
    state = np.zeros(mujoco.mj_stateSize(m, _state_spec()))
    mujoco.mj_getState(m, d, state, _state_spec())
    return state, np.array(env.raw.robots[0].gripper.current_action)


def _restore(env: Any, snap: tuple[np.ndarray, np.ndarray]) -> None:
    import mujoco

    m, d = env.sim.model._model, env.sim.data._data
    mujoco.mj_setState(m, d, snap[0], _state_spec())
    mujoco.mj_forward(m, d)
    robot = env.raw.robots[0]
    robot.gripper.current_action = snap[1].copy()  # robosuite's finger command integrator, outside MuJoCo's state
    robot.controller.update(force=True)
    robot.controller.reset_goal()


def _execute(env: Any, actions: np.ndarray, hold: int) -> np.ndarray:
    for a in actions:
        env.step(np.clip(a, -1.0, 1.0))
    still = np.zeros(7)
    still[6] = actions[-1, 6]
    for _ in range(hold):
        env.step(still)
    return env.eef_pose()[0]


def classify(seg: np.ndarray, modes: np.ndarray, realised: float) -> str:
    """``open|held`` + ``still|move|blocked`` for one segment's actions, motion modes and realised translation (m)."""
    grip = "held" if float(np.median(seg[:, 6])) > 0 else "open"
    asked = float(np.linalg.norm(seg[:, :3].sum(axis=0))) * POS_SCALE
    if asked > 0.01 and realised < 0.5 * FREE_GAIN * asked:
        kind = "blocked"
    else:
        kind = "still" if np.mean(modes == 0) > 0.5 else "move"
    return f"{grip}-{kind}"


def drift_segments(env: Any, ep: Any, speeds: list[float], seed: int, hold: int) -> list[dict]:
    from tempovla.eval.replay import start_of
    from tempovla.retime import ActionLayout, retime, segment
    from tempovla.retime.segment import motion_modes

    layout = ActionLayout.preset("libero")
    src = ep.actions
    bounds = segment(src, layout)
    modes = motion_modes(src, layout)
    start, settle = start_of(ep)
    env.reset(start, settle_steps=settle)
    snaps = []
    for k in range(len(bounds) - 1):
        snaps.append(_snapshot(env))
        for a in src[bounds[k] : bounds[k + 1]]:
            env.step(np.clip(a, -1.0, 1.0))
    rows = []
    for k in range(len(bounds) - 1):
        seg = src[bounds[k] : bounds[k + 1]]
        _restore(env, snaps[k])
        p0 = env.eef_pose()[0]
        ref = _execute(env, seg, hold)
        row: dict[str, Any] = {
            "segment": k,
            "start": int(bounds[k]),
            "length": len(seg),
            "asked_cm": round(float(np.linalg.norm(seg[:, :3].sum(axis=0))) * POS_SCALE * 100, 3),
            "realised_cm": round(float(np.linalg.norm(ref - p0)) * 100, 3),
            "class": classify(seg, modes[bounds[k] : bounds[k + 1]], float(np.linalg.norm(ref - p0))),
            "error_cm": {},
        }
        for i, s in enumerate(speeds):
            r = retime(seg, s, layout, rng=np.random.default_rng([seed, k, i]), boundaries=np.array([0, len(seg)]))
            _restore(env, snaps[k])
            end = _execute(env, r.actions, hold)
            row["error_cm"][str(s)] = np.round((end - ref) * 100, 3).tolist()
        rows.append(row)
    return rows


def summarise(rows: list[dict], speeds: list[float]) -> dict[str, dict]:
    """Per class: segments, mean length, mean |error| (cm) and mean signed error per axis, per speed."""
    by: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        by[r["class"]].append(r)
    out = {}
    for cls in sorted(by):
        rs = by[cls]
        entry: dict[str, Any] = {
            "segments": len(rs),
            "mean_length": round(float(np.mean([r["length"] for r in rs])), 1),
        }
        for s in speeds:
            e = np.array([r["error_cm"][str(s)] for r in rs])
            entry[f"abs_{s}"] = round(float(np.linalg.norm(e, axis=1).mean()), 3)
            entry[f"signed_{s}"] = np.round(e.mean(axis=0), 3).tolist()
        out[cls] = entry
    return out


def pace_check(env: Any, hold: int = 20) -> list[dict]:
    """The free hand asked for 50 cm along x and along z at four paces from one state; realised displacement (cm)."""
    snap = _snapshot(env)
    p0 = env.eef_pose()[0]
    rows = []
    for axis in (0, 2):
        for per_step, steps in ((1.0, 10), (0.5, 20), (0.25, 40), (0.125, 80)):
            acts = np.zeros((steps, 7))
            acts[:, axis] = per_step
            acts[:, 6] = -1.0
            _restore(env, snap)
            moved = (_execute(env, acts, hold) - p0) * 100
            rows.append(
                {"axis": "xyz"[axis], "per_step": per_step, "steps": steps, "moved_cm": moved.round(3).tolist()}
            )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--pace-check", action="store_true", help="the free hand's displacement at four paces, no data")
    ap.add_argument("--episodes", type=int, default=None, help="per file")
    ap.add_argument("--files", default=None, help="file indices of the folder, e.g. 0,3 (default: all)")
    ap.add_argument("--speeds", default="0.5,0.75,1.25,2")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hold", type=int, default=10, help="still steps after each copy of a segment")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    os.environ.setdefault(QUIET_ENV, "1")
    from tempovla.eval.replay import iter_units
    from tempovla.sim.env import make_env

    if args.pace_check:
        from tempovla.sim.env import SETTLE_STEPS, init_states

        env = make_env("libero_10", 0)
        try:
            env.reset(init_states("libero_10", 0)[0], settle_steps=SETTLE_STEPS)
            rows = pace_check(env)
        finally:
            env.close()
        for r in rows:
            moved = r["moved_cm"]
            along = moved["xyz".index(r["axis"])]
            print(
                f"{r['axis']}: {r['per_step']:5.3f} x {r['steps']:2d} steps asks 50 cm, moved {moved} cm "
                f"({along / 50:.3f} of it)"
            )
        if args.json:
            write_json_atomic(args.json, rows)
        return
    if not args.dataset:
        raise SystemExit("give a DATASET folder (or --pace-check)")
    speeds = [s for s in parse_speeds(args.speeds) if s != 1]
    if not speeds:
        raise SystemExit(f"--speeds {args.speeds!r}: give at least one speed other than 1")
    pick = {int(x) for x in args.files.split(",")} if args.files else None
    rows: list[dict] = []
    totals: list[dict] = []
    for fi, _, suite, task, eps in iter_units(args.dataset, args.episodes, pick):
        env = make_env(suite, task)
        try:
            for ep in eps:
                seg_rows = drift_segments(env, ep, speeds, args.seed, args.hold)
                total = {
                    str(s): np.round(np.sum([r["error_cm"][str(s)] for r in seg_rows], axis=0), 2).tolist()
                    for s in speeds
                }
                print(
                    f"f{fi} {suite} task {task} {ep.name}: {len(seg_rows)} segments, summed error (cm) {total}",
                    flush=True,
                )
                for r in seg_rows:
                    r.update(file_index=fi, suite=suite, task=task, episode=ep.name)
                    rows.append(r)
                totals.append({"file_index": fi, "task": task, "episode": ep.name, "summed_error_cm": total})
        finally:
            env.close()
    if not rows:
        raise SystemExit(f"no demonstrations read from {args.dataset!r}")
    summary = summarise(rows, speeds)
    norms = {str(s): [float(np.linalg.norm(t["summed_error_cm"][str(s)])) for t in totals] for s in speeds}
    print(
        f"{len(totals)} demos; |summed error| (cm) median [quartiles]:",
        "; ".join(
            f"{s}x {np.median(v):.2f} [{np.percentile(v, 25):.2f}, {np.percentile(v, 75):.2f}]"
            for s, v in norms.items()
        ),
    )
    print(f"{'class':14s} {'segs':>5s} {'len':>6s}", *(f"|err| {s}x".rjust(12) for s in speeds))
    for cls, e in summary.items():
        print(f"{cls:14s} {e['segments']:5d} {e['mean_length']:6.1f}", *(f"{e[f'abs_{s}']:12.3f}" for s in speeds))
    for cls, e in summary.items():
        print(f"{cls:14s} signed (x, y, z) cm:", "; ".join(f"{s}x {e[f'signed_{s}']}" for s in speeds))
    if args.json:
        write_json_atomic(args.json, {"speeds": speeds, "summary": summary, "demos": totals, "segments": rows})


if __name__ == "__main__":
    main()
