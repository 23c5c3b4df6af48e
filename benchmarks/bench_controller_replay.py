"""Open-loop replay of re-timed demonstrations under execution-side controller presets (issue: controller co-tuning).

For each preset and speed, every selected demonstration is re-timed (exact mode), replayed from its stored initial
state with the preset applied (``tempovla.sim.controller.ControlledEnv``, told the commanded speed), then held still
for 30 steps. Reports success, the controller gap per *policy* step (requested ``a * 5 cm`` vs realised over the
0.05 s step) and per *controller* step (the target sent in one control interval vs the motion realised in it), the
controller steps per policy step, the wall time and the mean jerk of the end-effector path (the honest costs), and
the mean steps to success with the speed-up they make over the same preset's 1x on the demos both finished.

A dataset of absolute targets (``tempovla targets``: layout ``eef_absolute_quat``) is re-timed along its path and
replayed under absolute presets (``track``, ``track2``, ``track3``, ``track_matched``); its gap is the distance left to
each target, and a failed replay holds its last target for the 30 steps.

Usage:  python benchmarks/bench_controller_replay.py DATASET_DIR [--demos 3] [--files 3]
            [--presets default,wide,matched] [--speeds 1,2,3] [--json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from tempovla.data import read_episodes
from tempovla.eval.replay import start_of
from tempovla.retime import ActionLayout, retime
from tempovla.sim.controller import ControlledEnv, controller_preset, jerk, step_gap, target_gap
from tempovla.sim.env import make_env
from tempovla.sim.targets import ABSOLUTE_LAYOUT

HOLD_STEPS = 30


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--files", type=int, default=3, help="task files to use (first N)")
    ap.add_argument("--demos", type=int, default=3, help="demonstrations per file")
    ap.add_argument("--presets", default="default,wide,matched")
    ap.add_argument("--speeds", default="1,2,3")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    presets = [controller_preset(p) for p in args.presets.split(",")]
    speeds = [float(s) for s in args.speeds.split(",")]
    files = sorted(Path(args.dataset).glob("*.hdf5"))[: args.files]
    if not files:
        raise SystemExit(f"{args.dataset}: no .hdf5 files")
    rows: dict[tuple[str, float], dict] = {}
    for f in files:
        eps = read_episodes(f)[: args.demos]
        layout = ActionLayout.preset(str(eps[0].attrs.get("layout", "libero")))
        absolute = layout.name == ABSOLUTE_LAYOUT
        env = make_env(eps[0].attrs["suite"], int(eps[0].attrs["task_index"]))
        for preset in presets:
            if preset.absolute != absolute:
                raise SystemExit(f"preset {preset.name!r} does not take the {layout.name!r} actions of {f.name}")
            ce = ControlledEnv(env, preset)
            for s in speeds:
                row = rows.setdefault(
                    (preset.name, s),
                    {
                        "success": 0,
                        "n": 0,
                        "gap_step": [],
                        "gap_ctrl": [],
                        "ctrl_per_step": [],
                        "jerk": [],
                        "wall_s": 0.0,
                        "steps": {},
                    },
                )
                for i, ep in enumerate(eps):
                    r = retime(ep.actions, s, layout, rng=np.random.default_rng(i))
                    t0 = time.perf_counter()
                    start, settle = start_of(ep)
                    ce.reset(start, settle_steps=settle)
                    ce.set_speed(s)
                    steps0 = ce.policy_steps
                    n_sub = preset.at_speed(s)[0]
                    pos, rot = ce.eef_pose()
                    path, gaps, ok = [pos], [], False
                    for a in r.actions:
                        ce.step(a)
                        new_pos, new_rot = ce.eef_pose()
                        if absolute:
                            gaps.append(target_gap(a, new_pos, new_rot)[0])
                        else:
                            gaps.append(
                                step_gap(a, pos, rot, new_pos, new_rot, action_range=n_sub * preset.action_range)[0]
                            )
                        pos, rot = new_pos, new_rot
                        path.append(pos)
                        if ce.check_success():
                            ok = True
                            break
                    hold = r.actions[-1].copy() if absolute else np.r_[np.zeros(6), r.actions[-1, 6]]
                    for _ in range(0 if ok else HOLD_STEPS):
                        ce.step(hold)
                        if ce.check_success():
                            ok = True
                            break
                    if ok:
                        row["steps"][(f.name, i)] = ce.policy_steps - steps0
                    row["success"] += ok
                    row["n"] += 1
                    row["gap_step"].append(float(np.mean(gaps)))
                    row["gap_ctrl"].append(ce.control_gap["pos"] / max(ce.control_gap["n"], 1))
                    row["ctrl_per_step"].append(ce.control_gap["n"] / max(ce.policy_steps - steps0, 1))
                    row["jerk"].append(jerk(np.asarray(path)))
                    row["wall_s"] += time.perf_counter() - t0
        env.close()

    def speedup(p: str, d: dict) -> float | None:
        ref = rows.get((p, 1.0), {}).get("steps", {})
        both = [k for k in d["steps"] if k in ref]
        return sum(ref[k] for k in both) / sum(d["steps"][k] for k in both) if both else None

    out = [
        {
            "preset": p,
            "speed": s,
            "successes": d["success"],
            "episodes": d["n"],
            "success_rate": d["success"] / d["n"],
            "gap_pos_per_policy_step": float(np.mean(d["gap_step"])),
            "gap_pos_per_controller_step": float(np.mean(d["gap_ctrl"])),
            "controller_steps_per_policy_step": float(np.mean(d["ctrl_per_step"])),
            "jerk": float(np.mean(d["jerk"])),
            "wall_s": d["wall_s"],
            "mean_steps": float(np.mean(list(d["steps"].values()))) if d["steps"] else None,
            "speedup_over_1x": speedup(p, d),
        }
        for (p, s), d in rows.items()
    ]
    if args.json:
        print(json.dumps({"dataset": args.dataset, "rows": out}))
        return
    print(
        "| preset | speed | success | gap/policy step (m) | gap/controller step (m) | controller steps/step "
        "| jerk (m/s^3) | steps | speed-up over 1x |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in out:
        steps = "-" if r["mean_steps"] is None else f"{r['mean_steps']:.0f}"
        up = "-" if r["speedup_over_1x"] is None else f"{r['speedup_over_1x']:.2f}x"
        print(
            f"| {r['preset']} | {r['speed']:g}x | {r['successes']}/{r['episodes']} "
            f"| {r['gap_pos_per_policy_step']:.4f} | {r['gap_pos_per_controller_step']:.4f} "
            f"| {r['controller_steps_per_policy_step']:.0f} | {r['jerk']:.1f} | {steps} | {up} |"
        )


if __name__ == "__main__":
    main()
