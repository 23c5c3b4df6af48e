"""Compare two ``tempovla generate`` runs of the same placements attempt by attempt: which fresh placements each
expert kept, the discordant pairs with the exact McNemar p-value, and how many kept demos are byte-identical.

Both folders must come from the same suite, ``--seed`` and one attempt per placement (``--max-attempts`` equal to
``--episodes-per-task``), with two versions of the experts (the old one, say, from a git worktree on
``PYTHONPATH``): attempt ``a`` of task ``k`` then starts from the same placement and pace in both, and a demo that did
not change is identical to the action. Each kept demo records its attempt (the ``attempt`` attribute).

Usage:  python tools/compare_demos.py OLD_DIR NEW_DIR [--attempts N] [--json OUT]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tempovla.common import write_json_atomic
from tempovla.eval.metrics import mcnemar_p, wilson_interval


def kept_demos(folder: Path) -> dict[int, dict[int, np.ndarray]]:
    """``{task: {attempt: actions}}`` of the kept demos of every task file in ``folder``."""
    import h5py

    if not folder.is_dir():
        raise SystemExit(f"not a folder: {str(folder)!r}")
    files = sorted(folder.glob("*.hdf5"))
    if not files:
        raise SystemExit(f"no task files (*.hdf5) in {str(folder)!r}")
    out: dict[int, dict[int, np.ndarray]] = {}
    for path in files:
        with h5py.File(path, "r") as f:
            data = f.get("data")
            if data is None or "task_index" not in data.attrs:
                raise SystemExit(f"{str(path)!r} is not a task file of tempovla generate (no data/task_index)")
            task = int(data.attrs["task_index"])
            if task in out:
                raise SystemExit(f"two files of task {task} in {str(folder)!r}: compare one run's folder to another's")
            demos = out.setdefault(task, {})
            for name in data:
                group = data[name]
                if "attempt" not in group.attrs:
                    raise SystemExit(f"{path.name}: demo {name!r} has no 'attempt' attribute (made before it existed)")
                demos[int(group.attrs["attempt"])] = np.asarray(group["actions"])
    return out


def compare(old: dict, new: dict, attempts: int) -> dict:
    """Per task and overall: kept counts among attempts ``0 .. attempts - 1``, discordant attempts, identical demos."""
    rows, totals = [], {"old": 0, "new": 0, "only_old": 0, "only_new": 0, "identical": 0, "both": 0}
    for task in sorted(set(old) | set(new)):
        a = {k: v for k, v in old.get(task, {}).items() if k < attempts}
        b = {k: v for k, v in new.get(task, {}).items() if k < attempts}
        both = sorted(set(a) & set(b))
        same = sum(1 for k in both if a[k].shape == b[k].shape and np.array_equal(a[k], b[k]))
        row = {
            "task": task,
            "old": len(a),
            "new": len(b),
            "only_old": sorted(set(a) - set(b)),
            "only_new": sorted(set(b) - set(a)),
            "identical": same,
            "both": len(both),
            "mean_steps_old": float(np.mean([len(v) for v in a.values()])) if a else 0.0,
            "mean_steps_new": float(np.mean([len(v) for v in b.values()])) if b else 0.0,
        }
        rows.append(row)
        for key in ("old", "new", "identical", "both"):
            totals[key] += row[key]
        totals["only_old"] += len(row["only_old"])
        totals["only_new"] += len(row["only_new"])
    n = attempts * len(rows)
    totals["attempts"] = n
    totals["mcnemar_p"] = mcnemar_p(totals["only_old"], totals["only_new"])
    totals["old_interval"] = wilson_interval(totals["old"], n)
    totals["new_interval"] = wilson_interval(totals["new"], n)
    return {"attempts_per_task": attempts, "tasks": rows, "all": totals}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("old", type=Path, help="folder of the first run's task files")
    parser.add_argument("new", type=Path, help="folder of the second run's task files (same suite, seed, placements)")
    parser.add_argument("--attempts", type=int, default=None, help="attempts per task to compare (default: all kept)")
    parser.add_argument("--json", type=Path, default=None, help="also write the comparison here")
    args = parser.parse_args()
    if args.attempts is not None and args.attempts < 1:
        raise SystemExit(f"--attempts must be at least 1, got {args.attempts}")
    old, new = kept_demos(args.old), kept_demos(args.new)
    attempts = args.attempts
    if attempts is None:
        attempts = 1 + max((k for demos in (*old.values(), *new.values()) for k in demos), default=0)
    result = compare(old, new, attempts)
    print(f"{'task':>4}  {'old':>7}  {'new':>7}  {'only old':<16} {'only new':<16} {'identical':>9}  steps old -> new")
    for r in result["tasks"]:
        print(
            f"{r['task']:>4}  {r['old']:>3}/{attempts:<3}  {r['new']:>3}/{attempts:<3}  {r['only_old']!s:<16} "
            f"{r['only_new']!s:<16} {r['identical']:>4}/{r['both']:<4}  {r['mean_steps_old']:.0f} -> "
            f"{r['mean_steps_new']:.0f}"
        )
    t = result["all"]
    lo_o, hi_o = t["old_interval"]
    lo_n, hi_n = t["new_interval"]
    print(
        f" all  old {t['old']}/{t['attempts']} [{100 * lo_o:.0f}, {100 * hi_o:.0f}]  new {t['new']}/{t['attempts']} "
        f"[{100 * lo_n:.0f}, {100 * hi_n:.0f}]  only old {t['only_old']}, only new {t['only_new']}, exact McNemar "
        f"p = {t['mcnemar_p']:.3g}  identical {t['identical']}/{t['both']}"
    )
    if args.json is not None:
        write_json_atomic(args.json, result)


if __name__ == "__main__":
    main()
