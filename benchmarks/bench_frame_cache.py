"""What the frame cache saves: a vision training's own memory with the camera frames read plainly and memory-mapped.

    python benchmarks/bench_frame_cache.py [--demos 200] [--samples 2000] [--json]

Writes synthetic demos with two 128x128 cameras (gzip, as ``tempovla generate --images`` stores them) to a temporary
folder, then in a fresh process per mode reads them as ``tempovla train`` does (``read_episodes`` +
``prepare_demos``) and draws ``--samples`` training samples (online VSTA, five speeds): plainly, through an empty
``--frame-cache`` (decoding into it), and through the filled one. Prints per mode the read time, samples/s, and the
process's anonymous resident memory (``RssAnon``: what no other process can share and the kernel cannot reclaim) and
file-backed resident memory (``RssFile``: the mapped frames, shared by every process that maps them and given back
under pressure), with the anonymous memory as a ratio to the plain read's.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CAMERAS = ("agentview_rgb", "eye_in_hand_rgb")
SPEEDS = (0.5, 0.75, 1.0, 1.25, 1.5)


def memory_mb() -> dict[str, float]:
    """This process's ``RssAnon`` and ``RssFile`` in MB (Linux)."""
    fields = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("RssAnon", "RssFile"):
            fields[key] = int(value.split()[0]) / 1024
    return fields


def child(data: str, cache: str | None, samples: int) -> dict:
    from tempovla.data.episodes import read_episodes
    from tempovla.policy.dataset import VSTADataset, prepare_demos
    from tempovla.retime import ActionLayout

    layout = ActionLayout.preset("libero")
    t0 = time.perf_counter()
    demos = prepare_demos(read_episodes(data, frame_cache=cache), layout, image_keys=CAMERAS)
    read_s = time.perf_counter() - t0
    ds = VSTADataset(demos, SPEEDS, layout, 16, seed=0)
    t0 = time.perf_counter()
    for i in range(samples):
        ds[i]
    rate = samples / (time.perf_counter() - t0)
    frames = sum(len(d.images[CAMERAS[0]]) for d in demos)
    return {"read_s": read_s, "samples_per_s": rate, "frames": frames, **memory_mb()}


def write_data(path: Path, demos: int) -> None:
    from tempovla.data.episodes import write_episodes
    from tempovla.policy.synthetic import reach_episodes

    episodes = reach_episodes(demos, seed=0, image_size=128)
    for ep in episodes:
        ep.obs["eye_in_hand_rgb"] = np.ascontiguousarray(np.roll(ep.obs["agentview_rgb"], 7, axis=2))
    write_episodes(path, episodes)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", type=int, default=200)
    ap.add_argument("--samples", type=int, default=2000, help="training samples drawn per mode")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--child", nargs=2, metavar=("DATA", "CACHE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        data, cache = args.child
        print(json.dumps(child(data, cache or None, args.samples)))
        return
    if args.demos < 1 or args.samples < 1:
        ap.error(f"--demos and --samples must be >= 1, got {args.demos} and {args.samples}")
    rows = {}
    with tempfile.TemporaryDirectory(prefix="bench_frame_cache_") as tmp:
        data = Path(tmp) / "cams.hdf5"
        write_data(data, args.demos)
        cache = str(Path(tmp) / "cache")
        for mode, where in (("plain read", ""), ("cache, first read", cache), ("cache, mapped", cache)):
            cmd = [sys.executable, __file__, "--samples", str(args.samples), "--child", str(data), where]
            done = subprocess.run(cmd, capture_output=True, text=True)
            if done.returncode != 0:
                raise SystemExit(f"{mode} failed: {done.stderr.strip().splitlines()[-1:]}")
            rows[mode] = json.loads(done.stdout.strip().splitlines()[-1])
    if args.json:
        print(json.dumps(rows))
        return
    base = rows["plain read"]["RssAnon"]
    print(f"{args.demos} demos, {rows['plain read']['frames']} frames of two 128x128 cameras, {args.samples} samples")
    print(f"{'mode':<20} {'read s':>7} {'samples/s':>10} {'RssAnon MB':>11} {'RssFile MB':>11} {'anon ratio':>11}")
    for mode, r in rows.items():
        print(
            f"{mode:<20} {r['read_s']:7.2f} {r['samples_per_s']:10.0f} {r['RssAnon']:11.0f} {r['RssFile']:11.0f} "
            f"{r['RssAnon'] / base:10.2f}x"
        )


if __name__ == "__main__":
    main()
