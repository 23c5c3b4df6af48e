"""``tempovla export``: demonstrations out to another stack's dataset format. Only argparse / stdlib at import time."""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

FORMATS = ("lerobot", "libero")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``export`` subparser."""
    e = subparsers.add_parser(
        "export",
        help="write demonstrations as a LeRobot v3 dataset (to train pi0.5 / SmolVLA in LeRobot) or in LIBERO's "
        "released HDF5 layout",
        description="Read DATASET (HDF5 / npz file or folder, or a LeRobot dataset) and write it as a LeRobot v3 "
        "dataset directory (--format lerobot): observation.state, action, the task string, camera images when "
        "present, and the simulator states (sim_state) for replay; written to a hidden temporary folder, then "
        "renamed: a failed export leaves nothing behind; needs pyarrow (pip install 'tempovla[lerobot]'), not "
        "LeRobot. --format libero writes LIBERO's released layout instead, one <TASK_NAME>_demo.hdf5 per task in "
        "OUT (ee_pos, ee_ori, gripper_states, robot_states, cameras as robosuite renders them; each file atomic).",
    )
    e.add_argument("dataset", help="HDF5 / npz file or folder of demonstrations")
    e.add_argument("--format", choices=FORMATS, default="lerobot", help="output format (default %(default)s)")
    e.add_argument("--out", required=True, help="dataset root to create (must not exist)")
    e.add_argument("--repo-id", help="the dataset's name in LeRobot, e.g. tempovla/libero_object (--format lerobot)")
    e.add_argument("--fps", type=int, default=None, help="frame rate (default: the control frequency in env_args)")
    e.add_argument("--state-key", default="state", help="observation holding the state (default %(default)s)")
    e.add_argument(
        "--image-keys",
        default=None,
        help="comma-separated camera observations (default: every uint8 (T, H, W, 3) observation; '' for none)",
    )
    e.add_argument("--robot-type", default=None, help="LeRobot robot_type field (e.g. panda)")
    # problem_info: how --format libero learns a task's BDDL problem_name / domain_name, (suite, task_index) -> dict
    # or None. The data layer knows no simulator: the tempovla command, above every layer, sets the simulator's lookup
    # here (tempovla.cli); without one, the writer's defaults
    e.set_defaults(func=run_export, problem_info=None)


def run_export(args: argparse.Namespace) -> int:
    from tempovla.data import read_episodes
    from tempovla.data.lerobot import export_lerobot

    if args.format == "libero":
        return _export_libero(args)
    if not args.repo_id:
        raise ValueError("--format lerobot needs --repo-id NAME (e.g. tempovla/libero_object)")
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


def _export_libero(args: argparse.Namespace) -> int:
    """``--format libero``: one released-layout file per task in ``--out`` (a folder that must not hold them)."""
    from pathlib import Path

    from tempovla.data import read_episodes
    from tempovla.data.libero_release import release_file_name, write_libero_release

    start = time.perf_counter()
    episodes = read_episodes(args.dataset, load_obs=True)
    by_file: dict[str, list] = {}
    for ep in episodes:
        by_file.setdefault(release_file_name(ep), []).append(ep)
    out = Path(args.out)
    clash = [name for name in by_file if (out / name).exists()]
    if clash:
        raise ValueError(f"{out / clash[0]} already exists; remove it or choose another --out (never overwritten)")
    lookup = getattr(args, "problem_info", None)
    for name, group in by_file.items():
        write_libero_release(out / name, group, problem_info=_problem_info(group[0], lookup))
    frames = sum(len(ep) for ep in episodes)
    print(
        f"wrote {len(episodes)} episodes, {frames} frames, {len(by_file)} tasks to {out} "
        f"(LIBERO's released layout) in {time.perf_counter() - start:.1f} s"
    )
    return 0


def _problem_info(ep, lookup: Callable[[str, int], dict | None] | None) -> dict | None:
    """The BDDL ``problem_name`` / ``domain_name`` of the episode's task from ``lookup``, when there is one and the
    episode names its task (else the writer's defaults)."""
    suite, index = ep.attrs.get("suite"), ep.attrs.get("task_index")
    if lookup is None or suite is None or index is None:
        return None
    return lookup(str(suite), int(index))
