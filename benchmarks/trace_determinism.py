"""Does an episode depend on anything its stored start state does not hold? (issue 15, the determinism bug)

    python benchmarks/trace_determinism.py [--suite libero_spatial] [--task 4] [--seed 0] [--attempt 1] [--no-pin]

``generate``'s situation: one env records attempts 0..A of a task with the expert (fresh placements, LIBERO's 10
settle steps). Then attempt A's start (``init_state`` plus the settle steps) is reset in that env and in a fresh one,
and everything outside the stored state is compared: every numeric field of MuJoCo's ``mjData``, the model's body
poses, and the numeric attributes of robosuite's robot, OSC controller, gripper and env. Finally attempt A's recorded
actions are replayed open-loop in both envs and the first step whose state differs from the recorded one is printed.
``--no-pin`` turns off the wrapper's fixture pin (:meth:`tempovla.sim.env.LiberoEnv._pin_fixtures`) to show the bug.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from tempovla.quiet import QUIET_ENV


def snapshot(env) -> dict[str, np.ndarray]:
    """Everything numeric that a reset could leave behind outside the flattened MuJoCo state."""
    d = env.sim.data._data
    out: dict[str, np.ndarray] = {}
    for k in dir(d):
        if k.startswith("_"):
            continue
        try:
            v = getattr(d, k)
        except Exception:  # noqa: BLE001 - some mjData properties raise on an empty arena
            continue
        if isinstance(v, np.ndarray) and v.dtype.kind in "fiu":
            out[f"mjData.{k}"] = np.array(v)
    out["model.body_pos"] = np.array(env.sim.model.body_pos)
    out["model.body_quat"] = np.array(env.sim.model.body_quat)
    robot = env.raw.robots[0]
    for name, obj in (("robot", robot), ("controller", robot.controller), ("gripper", robot.gripper), ("env", env.raw)):
        for k, v in vars(obj).items():
            if isinstance(v, (np.ndarray, float, int, np.floating)) and not isinstance(v, bool):
                try:
                    out[f"{name}.{k}"] = np.array(v, dtype=float)
                except (TypeError, ValueError):
                    pass
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--task", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--attempt", type=int, default=1)
    ap.add_argument("--no-pin", action="store_true", help="leave LIBERO's fixture placement as it is (the bug)")
    args = ap.parse_args()
    if args.attempt < 0:
        raise SystemExit(f"--attempt must be >= 0, got {args.attempt}")
    os.environ.setdefault(QUIET_ENV, "1")
    from tempovla.expert.generate import EXPERT_MAX_STEPS, episode_rng, placement_seed
    from tempovla.expert.run import run_expert
    from tempovla.sim.env import SETTLE_STEPS, LiberoEnv, make_env

    if args.no_pin:
        LiberoEnv._pin_fixtures = lambda self: None  # type: ignore[method-assign]
    rec = make_env(args.suite, args.task)
    for a in range(args.attempt + 1):
        start = rec.sample_init_state(placement_seed(args.seed, args.task, a))
        res = run_expert(rec, start, episode_rng(args.seed, args.task, a), max_steps=EXPERT_MAX_STEPS[args.suite])
        print(f"attempt {a}: success {res.success}, {len(res.actions)} steps")
    fresh = make_env(args.suite, args.task)
    rec.reset(start, settle_steps=SETTLE_STEPS)
    fresh.reset(start, settle_steps=SETTLE_STEPS)
    a_snap, b_snap = snapshot(rec), snapshot(fresh)
    print(f"after reset + settle, recording env vs fresh env (attempt {args.attempt}'s start):")
    for k in sorted(set(a_snap) & set(b_snap)):
        x, y = a_snap[k], b_snap[k]
        if x.shape != y.shape or not np.array_equal(x, y, equal_nan=True):
            gap = float(np.nanmax(np.abs(x - y))) if x.shape == y.shape else float("nan")
            print(f"  {k}: differs, max |diff| {gap:.3g}")
    for name, env in (("fresh env", fresh), ("recording env", rec)):
        env.reset(start, settle_steps=SETTLE_STEPS)
        first = None
        for i, action in enumerate(res.actions):
            state = env.get_sim_state()
            if first is None and not np.array_equal(state, res.states[i]):
                first = (i, float(np.max(np.abs(state - res.states[i]))))
            env.step(action)
        where = "none" if first is None else f"step {first[0]} (max |diff| {first[1]:.3g})"
        print(
            f"replay in the {name}: first state that differs from the recording: {where}; success {env.check_success()}"
        )
    rec.close()
    fresh.close()


if __name__ == "__main__":
    main()
