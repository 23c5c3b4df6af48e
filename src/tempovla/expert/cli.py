"""The ``tempovla generate`` and ``tempovla targets`` subcommands. Only argparse / stdlib at import time."""

from __future__ import annotations

import argparse
import sys


def _int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``generate`` subparser."""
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
    t = subparsers.add_parser(
        "targets",
        help="copy generated demonstrations with absolute end-effector targets as their actions",
        description="Write a copy of tempovla generate's demonstrations whose actions are absolute targets: the "
        "controller frame's pose at the next recorded state (position, quaternion x y z w) and the gripper "
        "command (layout eef_absolute_quat; the delta actions are kept as delta_actions). Train on it with "
        "--layout eef_absolute_quat and evaluate with a tracking controller (--controller track_matched or track_ff). "
        "Atomic per file and resumable.",
    )
    t.add_argument("data", help="a generated HDF5 file or a folder of them")
    t.add_argument("--out", required=True, help="output folder (not the data's own)")
    t.add_argument("--no-progress", action="store_true", help="no line per file")
    t.set_defaults(func=run_targets)


def run_targets(args: argparse.Namespace) -> int:
    from tempovla.sim.targets import absolute_dataset

    absolute_dataset(args.data, args.out, progress=not args.no_progress)
    return 0


def run_generate(args: argparse.Namespace) -> int:
    from tempovla.common import config_from_args
    from tempovla.expert.generate import GenerateConfig, generate, generate_suites, parse_suites

    suites = parse_suites(args.suite)
    cfg = config_from_args(GenerateConfig, args, suite=suites[0])
    if len(suites) == 1:
        summaries = generate(cfg, show_progress=not args.no_progress)
    else:
        results = generate_suites(suites, cfg, show_progress=not args.no_progress)
        summaries = [s for suite in suites for s in results[suite]]
    return 0 if all(s["kept"] == cfg.episodes_per_task for s in summaries) else 1


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``python -m tempovla.expert.cli``), same behaviour as the top-level CLI."""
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
