"""Re-timing throughput: source frames re-timed per second, tempovla vs a per-frame Python Algorithm 1.

Runs on one core (thread pools pinned to 1) over LIBERO-length episodes (150-300 steps, 7-dim, piecewise motion with
noise, pauses and gripper switches). Both implementations run in the same process, on the same episodes, in the same
run, so the ratio is robust to the machine's load; the absolute figure is not, so it is printed as measured.

Settings, each for both modes:
  per-episode, segmentation cached  one `retime` call per demonstration (a data loader's __getitem__; segmentation is
                                    speed-independent, so it is computed once per demonstration)
  batch, segmentation cached        one `retime_batch` call per speed for all demonstrations (a collated batch)
  batch + segmentation              the same, segmenting every demonstration again in every pass
Two baselines, both Algorithm 1 frame by frame with segmentation: numpy row operations in the loop (how research code
is usually written), and plain Python floats and lists (the fastest per-frame Python we could write).

Usage:  python benchmarks/bench_retime.py [--episodes 400] [--repeats 5] [--json]
Targets (issue #2): >= 20x the baseline and >= 1 M source frames/s, in both modes.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from fractions import Fraction  # noqa: E402

import numpy as np  # noqa: E402

from tempovla.retime import ActionLayout, retime, retime_batch, segment  # noqa: E402

LAYOUT = ActionLayout.preset("libero")
SPEEDS = (0.5, 0.75, 1.25, 1.5, 2.0)


def make_episodes(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    episodes = []
    for _ in range(n):
        t = int(rng.integers(150, 301))
        a = np.zeros((t, 7))
        cuts = np.sort(rng.choice(np.arange(10, t - 10), size=5, replace=False))
        grip = -1.0
        for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, t], strict=True):
            if rng.random() < 0.15:
                a[lo:hi, :6] = rng.normal(scale=0.003, size=(hi - lo, 6))  # a pause
            else:
                v = rng.normal(size=6) * np.r_[0.5, 0.5, 0.5, 0.05, 0.05, 0.05]
                a[lo:hi, :6] = v + rng.normal(scale=0.03, size=(hi - lo, 6)) * np.r_[1, 1, 1, 0.1, 0.1, 0.1]
            if rng.random() < 0.4:
                grip = -grip
            a[lo:hi, 6] = grip
        episodes.append(a)
    return episodes


# ------------------------------------------------------------------------------------------- the baseline, per frame
def baseline_segment(actions, trans_eps=0.02, rot_eps=0.01, cos_thr=0.0):
    """Algorithm 1 line 2, frame by frame: mode changes, direction reversals, gripper switches."""
    bounds = [0]
    prev = None
    for i, a in enumerate(actions):
        tn = math.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2)
        rn = math.sqrt(a[3] ** 2 + a[4] ** 2 + a[5] ** 2)
        mode = (tn > trans_eps) + 2 * (rn > rot_eps)
        if prev is not None:
            pa, pmode, ptn, prn = prev
            cut = mode != pmode or abs(a[6] - pa[6]) > 0.5
            if not cut and mode & 1 and ptn > 0 and tn > 0:
                cut = (a[0] * pa[0] + a[1] * pa[1] + a[2] * pa[2]) / (tn * ptn) < cos_thr
            if not cut and mode & 2 and prn > 0 and rn > 0:
                cut = (a[3] * pa[3] + a[4] * pa[4] + a[5] * pa[5]) / (rn * prn) < cos_thr
            if cut:
                bounds.append(i)
        prev = (a, mode, tn, rn)
    bounds.append(len(actions))
    return bounds


def baseline_retime(actions, q, p, rng, bounds):
    """Algorithm 1 lines 3-13 as written, one frame and one chunk at a time."""
    out, valid = [], []
    for k in range(len(bounds) - 1):
        lo, hi = bounds[k], bounds[k + 1]
        r = min(int(rng.integers(q)), hi - lo)
        for i in range(lo, lo + r):
            out.append(list(actions[i]))
            valid.append(True)
        i = lo + r
        while i + q <= hi:
            delta = [0.0] * 6
            for f in range(i, i + q):
                for d in range(6):
                    delta[d] += actions[f][d]
            for step in range(p):
                out.append([x / p for x in delta] + [actions[i][6]])
                valid.append(step == 0)
            i += q
        for f in range(i, hi):
            out.append(list(actions[f]))
            valid.append(True)
    return out, valid


def numpy_baseline_segment(actions, trans_eps=0.02, rot_eps=0.01, cos_thr=0.0):
    """The same rule written the way research code usually is: numpy row operations inside a per-frame loop."""
    bounds = [0]
    for i in range(1, len(actions)):
        prev, cur = actions[i - 1], actions[i]
        pt, ct = np.linalg.norm(prev[:3]), np.linalg.norm(cur[:3])
        pr, cr = np.linalg.norm(prev[3:6]), np.linalg.norm(cur[3:6])
        pmode = int(pt > trans_eps) + 2 * int(pr > rot_eps)
        cmode = int(ct > trans_eps) + 2 * int(cr > rot_eps)
        cut = cmode != pmode or abs(cur[6] - prev[6]) > 0.5
        if not cut and cmode & 1:
            cut = np.dot(prev[:3], cur[:3]) / (pt * ct) < cos_thr
        if not cut and cmode & 2:
            cut = np.dot(prev[3:6], cur[3:6]) / (pr * cr) < cos_thr
        if cut:
            bounds.append(i)
    bounds.append(len(actions))
    return bounds


def numpy_baseline_retime(actions, q, p, rng, bounds):
    """Algorithm 1 with numpy row operations inside per-chunk / per-frame loops."""
    out, valid = [], []
    for k in range(len(bounds) - 1):
        lo, hi = bounds[k], bounds[k + 1]
        r = min(int(rng.integers(q)), hi - lo)
        for i in range(lo, lo + r):
            out.append(actions[i].copy())
            valid.append(True)
        i = lo + r
        while i + q <= hi:
            delta = actions[i : i + q, :6].sum(axis=0)
            for step in range(p):
                out.append(np.concatenate([delta / p, actions[i, 6:]]))
                valid.append(step == 0)
            i += q
        for f in range(i, hi):
            out.append(actions[f].copy())
            valid.append(True)
    return np.array(out), np.array(valid)


# ---------------------------------------------------------------------------------------------------------- timing
def frames_per_second(fn, episodes, repeats: int) -> float:
    best = float("inf")
    n_frames = sum(len(a) for a in episodes) * len(SPEEDS)
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n_frames / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=400)
    parser.add_argument("--baseline-episodes", type=int, default=40, help="the slow baselines run on a subset")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    episodes = make_episodes(args.episodes)
    base_eps = episodes[: args.baseline_episodes]
    base_lists = [a.tolist() for a in base_eps]
    fracs = [(f.numerator, f.denominator) for f in (Fraction(s).limit_denominator(32) for s in SPEEDS)]
    bounds = [segment(a, LAYOUT) for a in episodes]

    def per_episode(mode: str):
        def run():
            rng = np.random.default_rng(0)
            for s in SPEEDS:
                for a, b in zip(episodes, bounds, strict=True):
                    retime(a, s, LAYOUT, rng=rng, mode=mode, boundaries=b, validate=False)

        return run

    def batch(mode: str, with_segmentation: bool):
        def run():
            rng = np.random.default_rng(0)
            bl = [segment(a, LAYOUT) for a in episodes] if with_segmentation else bounds
            for s in SPEEDS:
                retime_batch(episodes, s, LAYOUT, rng=rng, mode=mode, boundaries=bl, validate=False)

        return run

    def baseline(seg_fn, retime_fn, data):
        def run():
            rng = np.random.default_rng(0)
            for q, p in fracs:
                for a in data:
                    retime_fn(a, q, p, rng, seg_fn(a))

        return run

    reps = max(1, args.repeats // 2)
    baselines = {
        "numpy_per_frame": frames_per_second(
            baseline(numpy_baseline_segment, numpy_baseline_retime, base_eps), base_eps, reps
        ),
        "scalar_per_frame": frames_per_second(baseline(baseline_segment, baseline_retime, base_lists), base_eps, reps),
    }
    # The baselines segment inside every call: compare them with the settings that do too.
    rows = []
    for mode in ("paper", "exact"):
        for setting, fn in (
            ("per-episode, segmentation cached", per_episode(mode)),
            ("batch, segmentation cached", batch(mode, False)),
            ("batch + segmentation", batch(mode, True)),
        ):
            fps = frames_per_second(fn, episodes, args.repeats)
            rows.append(
                {
                    "mode": mode,
                    "setting": setting,
                    "frames_per_s": fps,
                    **{f"speedup_vs_{k}": fps / v for k, v in baselines.items()},
                }
            )
    result = {"episodes": args.episodes, "speeds": SPEEDS, "baseline_frames_per_s": baselines, "rows": rows}
    if args.json:
        print(json.dumps(result))
        return
    mean_len = np.mean([len(a) for a in episodes])
    print(f"{args.episodes} episodes (mean {mean_len:.0f} steps, 7-dim) x speeds {SPEEDS}, one core")
    print(
        "baselines (Algorithm 1 per frame, segmentation included): "
        + ", ".join(f"{k} {v:,.0f} frames/s" for k, v in baselines.items())
    )
    print(f"{'mode':<6} {'setting':<34} {'frames/s':>12} {'vs numpy/frame':>15} {'vs scalar/frame':>16}")
    for r in rows:
        print(
            f"{r['mode']:<6} {r['setting']:<34} {r['frames_per_s']:>12,.0f} "
            f"{r['speedup_vs_numpy_per_frame']:>14.1f}x {r['speedup_vs_scalar_per_frame']:>15.1f}x"
        )


if __name__ == "__main__":
    main()
