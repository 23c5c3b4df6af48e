"""The ``tempovla`` command: one subcommand per user task.

Each stage registers its own subcommands (``tempovla.expert.cli``, ``tempovla.policy.cli``, ...); those modules import
only the standard library at module level, so ``tempovla --help`` stays fast and works without the heavy extras.

A user's mistake (a bad value, a missing extra) is one line and exit status 2; ``--debug`` (or ``TEMPOVLA_DEBUG=1``)
shows the traceback instead. Third-party chatter (robosuite, LIBERO) is silenced unless ``--verbose``; both settings
reach the worker and child processes through the environment (``TEMPOVLA_DEBUG``, ``TEMPOVLA_QUIET``).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import sys
from collections.abc import Iterator, Sequence

from tempovla.common import env_flag, parse_speeds
from tempovla.quiet import QUIET_ENV, silence_if_requested

#: Stage modules that contribute subcommands through ``register(subparsers)``, in help order. Every one must import:
#: a missing or broken stage is a bug of the package, raised with its traceback, never skipped.
STAGE_CLIS = (
    "tempovla.data.cli",
    "tempovla.expert.cli",
    "tempovla.policy.cli",
    "tempovla.eval.cli",
    "tempovla.serve.cli",
)
#: The environment variable that turns on ``--debug`` (any value but empty or ``0``).
DEBUG_ENV = "TEMPOVLA_DEBUG"


def _cmd_stats(args: argparse.Namespace) -> int:
    from tempovla.data import bundled_path, read_episodes
    from tempovla.retime import ActionLayout
    from tempovla.retime.stats import dataset_stats, format_stats

    path = args.path or bundled_path("handover")
    episodes = read_episodes(path, load_obs=False)
    layout_name = args.layout or episodes[0].attrs.get("layout") or "libero"
    layout = ActionLayout.preset(layout_name)
    for ep in episodes:
        if ep.actions.shape[1] != layout.dim:
            raise ValueError(
                f"{path}: episode {ep.name} has action width {ep.actions.shape[1]}, layout "
                f"{layout.name!r} expects {layout.dim} (choose another with --layout)"
            )
    stats = dataset_stats(
        [ep.actions for ep in episodes],
        layout,
        parse_speeds(args.speeds),
        mode=args.mode,
        seed=args.seed,
        tempo=not args.no_tempo,
    )
    stats["path"] = str(path)
    if args.json:
        print(json.dumps(stats))
    else:
        print(f"{path}")
        print(format_stats(stats))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tempovla", description="Speed-controllable robot policies (TempoVLA).")
    from tempovla import __version__

    parser.add_argument("--version", action="version", version=f"tempovla {__version__}")
    parser.add_argument(
        "--debug", action="store_true", help=f"show the traceback of an error instead of one line (or {DEBUG_ENV}=1)"
    )
    parser.add_argument(
        "--verbose", action="store_true", help="show third-party output too (robosuite's warnings, LIBERO's info lines)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "stats",
        help="segmentation and re-timing statistics of a dataset (paper Table 1 data columns)",
        description="Segment every demonstration, re-time it to each speed and report segments per "
        "demo, mean segment length, Data Ratio, motion error and valid fraction. Without "
        "PATH, runs on the bundled real robosuite TwoArmHandover teleoperation demos.",
    )
    p.add_argument("path", nargs="?", help="HDF5 / npz file or directory (default: bundled handover demos)")
    p.add_argument("--layout", help="action layout preset (default: the file's 'layout' attribute, else libero)")
    p.add_argument("--speeds", default="0.5,0.75,1.25,1.5,2", help="comma-separated speeds (default %(default)s)")
    p.add_argument("--mode", choices=("exact", "paper"), default="exact", help="re-timing mode (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the chunk-start offsets (default %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--no-tempo", action="store_true", help="skip the tempo-normalization spread report")
    p.set_defaults(func=_cmd_stats)

    for module in STAGE_CLIS:
        try:
            stage = importlib.import_module(module)
        except ImportError as exc:
            raise ImportError(f"CLI stage {module!r} (tempovla.cli.STAGE_CLIS) does not import: {exc}") from exc
        stage.register(sub)
    # the composition root injects what a lower layer must not import: export --format libero's task lookup
    sub.choices["export"].set_defaults(problem_info=_libero_problem_info)
    return parser


def _libero_problem_info(suite: str, index: int) -> dict | None:
    """A LIBERO task's BDDL ``problem_name`` / ``domain_name`` by LIBERO's own parser, for ``tempovla export --format
    libero``; None without the simulator extra. Here, above every layer: ``tempovla.data`` knows no simulator."""
    try:
        from libero.libero.envs.bddl_utils import get_problem_info

        from tempovla.sim.env import task_info
    except ImportError:
        return None
    info = get_problem_info(task_info(suite, index).bddl_file)
    return {"problem_name": info["problem_name"], "domain_name": info["domain_name"]}


@contextlib.contextmanager
def _environment(**values: str) -> Iterator[None]:
    """Set environment variables for the command (worker and child processes inherit them), restored after."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, old in saved.items():
            if old is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = old


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = args.debug or env_flag(DEBUG_ENV)
    # quiet unless --verbose; a child started by a verbose parent (TEMPOVLA_QUIET=0 inherited) stays verbose
    quiet = "0" if args.verbose else os.environ.get(QUIET_ENV, "1")
    with _environment(**{QUIET_ENV: quiet, **({DEBUG_ENV: "1"} if debug else {})}):
        silence_if_requested()
        return _run(args, debug=debug)


def _run(args: argparse.Namespace, *, debug: bool) -> int:
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:
        if debug:
            raise
        print(f"tempovla {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:
        if debug or "pip install" not in str(exc):  # only a missing extra (our hints name the install) is the user's
            raise
        print(f"tempovla {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"tempovla {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
