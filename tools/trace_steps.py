"""Where an expert episode's steps go: each skill and primitive call of ``run_expert``, with its first step and length.

    python tools/trace_steps.py --suite libero_goal --task 3 --seed 61 --attempts 2 24 [--max-steps 1200]

Attempt ``a`` of ``--seed`` starts from the same fresh placement and pace as attempt ``a`` of ``tempovla generate
--seed``, so a failed attempt of a generate run is traced here step for step (``--max-steps`` above the suite's cap
shows how long it would have needed). The expert's methods are wrapped for the run only, to count the actions each
call records; the episode itself is unchanged (its actions are those of ``tempovla generate``). Prints, per attempt,
the plan's steps (``pick_place``, ``slide``, ...) and under them the calls that took ``--min-steps`` or more, with
``line_up`` and ``_align`` (the wrist's turns in place) always shown.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from typing import Any

from tempovla.quiet import QUIET_ENV

#: Plan-level skills of the skills expert (depth 0 in a plain plan), then the primitives they are made of.
SKILLS = ("slide", "swing", "turn", "push", "insert", "pick_place")
PRIMITIVES = ("pick", "place", "move", "line_up", "_align", "_drive", "_slide", "_retreat", "hold", "pause")
ALWAYS = ("line_up", "_align")


def instrument(cls: type, names: tuple[str, ...], log: list[tuple[int, str, int, int]]) -> Callable[[], None]:
    """Wrap ``names`` of ``cls`` so that each call appends ``(depth, name, first step, steps)`` to ``log``; returns
    the function that puts the originals back."""
    depth = [0]
    originals: dict[str, Any] = {}

    def wrap(name: str) -> None:
        original = getattr(cls, name)
        originals[name] = original

        def wrapped(self: Any, *args: Any, **kwargs: Any) -> Any:
            start = len(self.rec.actions)
            depth[0] += 1
            try:
                return original(self, *args, **kwargs)
            finally:
                depth[0] -= 1
                log.append((depth[0], name, start, len(self.rec.actions) - start))

        setattr(cls, name, wrapped)

    for name in names:
        if hasattr(cls, name):
            wrap(name)

    def restore() -> None:
        for name, original in originals.items():
            setattr(cls, name, original)

    return restore


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", default="libero_goal")
    ap.add_argument("--task", type=int, default=3)
    ap.add_argument("--seed", type=int, default=61)
    ap.add_argument("--attempts", type=int, nargs="+", default=[2])
    ap.add_argument("--max-steps", type=int, default=None, help="the episode's step cap (default: the suite's)")
    ap.add_argument("--min-steps", type=int, default=15, help="show primitive calls at least this long")
    args = ap.parse_args()
    if args.min_steps < 0:
        raise SystemExit(f"--min-steps must be >= 0, got {args.min_steps}")
    if min(args.attempts) < 0 or args.seed < 0:
        raise SystemExit(f"--attempts and --seed must be >= 0, got {args.attempts} and {args.seed}")
    if args.max_steps is not None and args.max_steps < 1:
        raise SystemExit(f"--max-steps must be >= 1, got {args.max_steps}")
    os.environ.setdefault(QUIET_ENV, "1")
    from tempovla.expert.generate import EXPERT_MAX_STEPS, episode_rng, placement_seed
    from tempovla.expert.run import run_expert
    from tempovla.expert.skills import SkillExpert
    from tempovla.sim.env import check_suite, make_env

    try:
        check_suite(args.suite)
        env = make_env(args.suite, args.task)
    except ValueError as exc:  # an unknown suite or a task index out of range: one line naming it
        raise SystemExit(str(exc)) from None
    cap = args.max_steps if args.max_steps is not None else EXPERT_MAX_STEPS[args.suite]
    log: list[tuple[int, str, int, int]] = []
    restore = instrument(SkillExpert, SKILLS + PRIMITIVES, log)
    try:
        for attempt in args.attempts:
            log.clear()
            start = env.sample_init_state(placement_seed(args.seed, args.task, attempt))
            result = run_expert(env, start, episode_rng(args.seed, args.task, attempt), max_steps=cap)
            print(
                f"{args.suite} task {args.task}, seed {args.seed} attempt {attempt}: "
                f"{'success' if result.success else 'failure (' + result.reason + ')'} in {len(result.actions)} steps"
                f" (cap {cap})"
            )
            top = min((d for d, name, _, _ in log if name in SKILLS), default=0)
            for depth, name, first, steps in sorted(log, key=lambda row: (row[2], row[0])):
                if depth < top or depth > top + 2:
                    continue
                if depth > top and steps < args.min_steps and name not in ALWAYS:
                    continue
                print(f"  {'  ' * (depth - top)}{name:<12s} from step {first:5d}  {steps:4d} steps")
    finally:
        env.close()
        restore()


if __name__ == "__main__":
    main()
