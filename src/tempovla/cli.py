"""The ``tempovla`` command: one subcommand per user task.

Each stage registers its own subcommands (``tempovla.sim.cli``, ``tempovla.policy.cli``, ...); those modules import
only the standard library at module level, so ``tempovla --help`` stays fast and works without the heavy extras.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Sequence

#: Stage modules that contribute subcommands through ``register(subparsers)``, in help order.
STAGE_CLIS = (
    "tempovla.data.cli",
    "tempovla.sim.cli",
    "tempovla.policy.cli",
    "tempovla.control.cli",
    "tempovla.eval.cli",
    "tempovla.serve.cli",
)


def parse_speeds(text: str) -> list[float]:
    """``"0.5,0.75,1"`` -> ``[0.5, 0.75, 1.0]``; a bad entry is named in the error."""
    speeds = []
    for token in text.split(","):
        token = token.strip()
        from tempovla.retime.core import check_speed

        try:
            speeds.append(check_speed(token))
        except ValueError:
            raise ValueError(f"bad speed {token!r} in {text!r}: expected comma-separated positive numbers") from None
    if not speeds:
        raise ValueError("no speeds given")
    return speeds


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
            importlib.import_module(module).register(sub)
        except ModuleNotFoundError as exc:
            if not (
                exc.name and module.startswith(exc.name)
            ):  # a stage exists but its own import failed: that is a bug, not a missing stage
                raise
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:
        print(f"tempovla {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:
        if "pip install" not in str(exc):  # only a missing extra (our hints name the install) is the user's to fix
            raise
        print(f"tempovla {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tempovla {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
