"""``tempovla export``: demonstrations out to another stack's dataset format. Only argparse / stdlib at import time."""

from __future__ import annotations

import argparse
import time

FORMATS = ("lerobot",)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``export`` subparser."""
    e = subparsers.add_parser(
        "export",
        help="write demonstrations as a LeRobot v3 dataset (to train pi0.5 / SmolVLA in LeRobot)",
        description="Read DATASET (HDF5 / npz file or folder, or a LeRobot dataset) and write it as a LeRobot v3 "
        "dataset directory: observation.state, action, the task string, camera images when present, and the "
        "simulator states (sim_state) for replay. Written to a hidden temporary folder, then renamed: a failed "
        "export leaves nothing behind. Needs pyarrow (pip install 'tempovla[lerobot]'), not LeRobot.",
    )
    e.add_argument("dataset", help="HDF5 / npz file or folder of demonstrations")
    e.add_argument("--format", choices=FORMATS, default="lerobot", help="output format (default %(default)s)")
    e.add_argument("--out", required=True, help="dataset root to create (must not exist)")
    e.add_argument("--repo-id", required=True, help="the dataset's name in LeRobot, e.g. tempovla/libero_object")
    e.add_argument("--fps", type=int, default=None, help="frame rate (default: the control frequency in env_args)")
    e.add_argument("--state-key", default="state", help="observation holding the state (default %(default)s)")
    e.add_argument(
        "--image-keys",
        default=None,
        help="comma-separated camera observations (default: every uint8 (T, H, W, 3) observation; '' for none)",
    )
    e.add_argument("--robot-type", default=None, help="LeRobot robot_type field (e.g. panda)")
    e.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    from tempovla.data import read_episodes
    from tempovla.data.lerobot import export_lerobot

    start = time.perf_counter()
    episodes = read_episodes(args.dataset, load_obs=True)
    keys = None if args.image_keys is None else [k.strip() for k in args.image_keys.split(",") if k.strip()]
    out = export_lerobot(
        episodes,
        args.out,
        args.repo_id,
        fps=args.fps,
        state_key=args.state_key,
        image_keys=keys,
        robot_type=args.robot_type,
        source=str(args.dataset),
    )
    frames = sum(len(ep) for ep in episodes)
    tasks = len({ep.attrs.get("language_instruction") for ep in episodes})
    print(
        f"wrote {len(episodes)} episodes, {frames} frames, {tasks} tasks to {out} "
        f"(LeRobot v3, repo id {args.repo_id}) in {time.perf_counter() - start:.1f} s"
    )
    return 0
