"""Cost of camera data: ``tempovla generate`` with and without ``--images``, core-seconds per kept demo, in one run.

    MUJOCO_GL=egl python benchmarks/bench_generate.py [--suite libero_object] [--task 0] [--demos 4] [--rounds 2]

Each round runs ``tempovla generate --workers 1`` four times, as separate processes, for one task and seed: state only
and with the cameras, each for 1 demo and for ``--demos`` demos (the modes' order rotates between rounds, so a change
in the machine's load weighs on both alike). The CPU time of a process (user + system, of the process and whatever
threads or children it ran: the software renderer's threads included) is its core-seconds. What a demo costs is
the difference between the long and the short run over the demos between them, so the interpreter's start, the
simulator's build and the renderer's context, paid once per process, are left out. Prints core-seconds and wall
seconds per kept demo for both modes, megabytes per demo, and the ratio cameras / state against the target of 2x or
less (issue 37). The demos are the same placements in both modes (same seed), so the expert does the same work.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tempovla.quiet import QUIET_ENV


def generate_once(suite: str, task: int, demos: int, images: bool, out: Path) -> dict:
    """One ``tempovla generate`` process: its CPU seconds, wall seconds, kept demos and bytes written."""
    cmd = [sys.executable, "-m", "tempovla.cli", "generate", "--suite", suite, "--tasks", str(task)]
    cmd += ["--episodes-per-task", str(demos), "--workers", "1", "--seed", "0", "--out", str(out), "--no-progress"]
    cmd += ["--images"] if images else []
    env = {**os.environ, QUIET_ENV: "1", "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"tempovla generate failed ({done.returncode}): {done.stderr.strip().splitlines()[-1:]}")
    kept = sum(json.loads(p.read_text())["kept"] for p in (out / ".summary").glob("*.json"))
    size = sum(p.stat().st_size for p in out.glob("*.hdf5"))
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"cpu_s": cpu, "wall_s": wall, "kept": kept, "bytes": size}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="libero_object")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--demos", type=int, default=4, help="demos of the long run (the short one keeps 1)")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    if args.demos < 2 or args.rounds < 1:
        ap.error(f"--demos must be >= 2 and --rounds >= 1, got {args.demos} and {args.rounds}")
    os.environ.setdefault("MUJOCO_GL", "egl")
    modes = {"state": False, "cameras": True}
    per_demo: dict[str, list[dict]] = {m: [] for m in modes}
    with tempfile.TemporaryDirectory(prefix="bench_generate_") as tmp:
        for r in range(args.rounds):
            order = list(modes) if r % 2 == 0 else list(modes)[::-1]
            for mode in order:
                short = generate_once(args.suite, args.task, 1, modes[mode], Path(tmp) / f"{mode}{r}_1")
                long = generate_once(args.suite, args.task, args.demos, modes[mode], Path(tmp) / f"{mode}{r}_n")
                extra = long["kept"] - short["kept"]
                if extra < 1:
                    raise SystemExit(f"the long {mode} run kept {long['kept']} demos, the short one {short['kept']}")
                per_demo[mode].append(
                    {
                        "cpu_s": (long["cpu_s"] - short["cpu_s"]) / extra,
                        "wall_s": (long["wall_s"] - short["wall_s"]) / extra,
                        "mb": long["bytes"] / long["kept"] / 1e6,
                    }
                )
                print(
                    f"round {r} {mode:7s}: {per_demo[mode][-1]['cpu_s']:.2f} core-s, "
                    f"{per_demo[mode][-1]['wall_s']:.2f} wall s, {per_demo[mode][-1]['mb']:.2f} MB a demo",
                    flush=True,
                )

    def mean(mode: str, key: str) -> float:
        return sum(x[key] for x in per_demo[mode]) / len(per_demo[mode])

    print(f"\n{args.suite} task {args.task}, {args.demos} demos against 1, {args.rounds} rounds (means):")
    print("| mode | core-s a demo | wall s a demo | MB a demo |\n|---|---|---|---|")
    for mode in modes:
        print(f"| {mode} | {mean(mode, 'cpu_s'):.2f} | {mean(mode, 'wall_s'):.2f} | {mean(mode, 'mb'):.2f} |")
    ratio = mean("cameras", "cpu_s") / mean("state", "cpu_s")
    print(f"cameras / state: {ratio:.2f}x core-seconds a kept demo (target <= 2x: {'met' if ratio <= 2 else 'missed'})")


if __name__ == "__main__":
    main()
