"""``tempovla generate`` and ``tempovla replay`` subcommands. Only argparse / stdlib at import time."""

from __future__ import annotations

import argparse
import json
import sys

from tempovla.common import parse_speeds


def _int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def _speeds(text: str) -> tuple[float, ...]:
    try:
        return parse_speeds(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``generate`` and ``replay`` subparsers."""
    g = subparsers.add_parser(
        "generate",
        help="generate LIBERO demonstrations with human-paced scripted experts",
        description="Write one LIBERO/robomimic HDF5 file per task (successful episodes only), each episode from a "
        "fresh placement (LIBERO's samplers, seeded) after LIBERO's 10 settle steps; atomic and resumable.",
    )
    g.add_argument(
        "--suite",
        required=True,
        help="libero_spatial, libero_object, libero_goal or libero_10; a comma list of them or all (each suite then "
        "goes to OUT/<suite>, with one summary line per suite)",
    )
    g.add_argument("--episodes-per-task", type=int, required=True, help="successful episodes to keep per task")
    g.add_argument("--out", required=True, help="output folder")
    g.add_argument("--tasks", type=_int_list, default=None, help="task indices, e.g. 0,3 (default: all)")
    g.add_argument("--images", action="store_true", help="also store 128x128 agentview and wrist images (slow)")
    g.add_argument("--workers", type=int, default=1, help="worker processes")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--max-attempts", type=int, default=None, help="attempts per task (default 3 * episodes + 10)")
    g.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="step cap of one expert episode (default 600, 1200 for libero_10). A longer cap keeps demos that a "
        "slow retry finishes late, and the longest demo sets the pace-matched budget tempovla eval derives",
    )
    g.add_argument(
        "--init-states",
        default="sampled",
        choices=("sampled", "fixed"),
        help="where episodes start: fresh placements from LIBERO's samplers (default; the 50 fixed states stay "
        "held out for evaluation) or the fixed initial states (attempt a from state a mod 50)",
    )
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g.set_defaults(func=run_generate)

    r = subparsers.add_parser(
        "replay",
        help="re-time demonstrations and replay them open-loop (paper Table 1)",
        description="Re-time every demonstration at each speed, replay it from its stored initial state and report "
        "Data Ratio, success, motion error, controller gap and clipping per speed.",
    )
    r.add_argument("dataset", help="an HDF5 file or a folder of them")
    r.add_argument("--speeds", type=_speeds, default=(0.5, 0.75, 1.0, 1.25, 1.5, 2.0))
    r.add_argument("--mode", default="exact", help="exact or paper")
    r.add_argument("--episodes", type=int, default=None, help="at most this many demonstrations per file")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--workers", type=int, default=1)
    r.add_argument(
        "--controller",
        default="default",
        help="execution-side controller preset: default, wide, stiff, substep, matched (see docs)",
    )
    r.add_argument("--json", action="store_true", help="print one JSON object on stdout instead of a table")
    r.add_argument("--per-episode", action="store_true", help="with --json, include the per-episode rows")
    r.add_argument("--no-progress", action="store_true")
    r.set_defaults(func=run_replay)


def run_generate(args: argparse.Namespace) -> int:
    from tempovla.sim.generate import GenerateConfig, generate, generate_suites, parse_suites

    suites = parse_suites(args.suite)
    cfg = GenerateConfig(
        suite=suites[0],
        episodes_per_task=args.episodes_per_task,
        out=args.out,
        tasks=args.tasks,
        images=args.images,
        workers=args.workers,
        seed=args.seed,
        max_attempts=args.max_attempts,
        max_steps=args.max_steps,
        init_states=args.init_states,
    )
    if len(suites) == 1:
        summaries = generate(cfg, show_progress=not args.no_progress)
    else:
        results = generate_suites(suites, cfg, show_progress=not args.no_progress)
        summaries = [s for suite in suites for s in results[suite]]
    return 0 if all(s["kept"] == cfg.episodes_per_task for s in summaries) else 1


def run_replay(args: argparse.Namespace) -> int:
    from tempovla.sim.replay import ReplayConfig, format_table, replay

    cfg = ReplayConfig(
        dataset=args.dataset,
        speeds=tuple(args.speeds),
        mode=args.mode,
        episodes=args.episodes,
        seed=args.seed,
        workers=args.workers,
        controller=args.controller,
    )
    import contextlib

    # LIBERO prints "[info] ..." lines on stdout while building suites; with --json, stdout carries one JSON object only
    with contextlib.redirect_stdout(sys.stderr) if args.json else contextlib.nullcontext():
        result = replay(cfg, show_progress=not (args.no_progress or args.json))
    if args.json:
        out = {k: v for k, v in result.items() if k != "per_episode" or args.per_episode}
        # failures always carry their reason, even without the per-episode rows
        out["failures"] = [
            {"file": r["file"], "episode": r["episode"], "speed": r["speed"], "reason": r["reason"]}
            for r in result["per_episode"]
            if not r["success"]
        ]
        json.dump(out, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(format_table(result))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``python -m tempovla.sim.cli``), same behaviour as the top-level CLI."""
    parser = argparse.ArgumentParser(prog="tempovla")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
