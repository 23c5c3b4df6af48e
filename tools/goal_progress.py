"""Where a policy's failures stop on the way to a multi-step goal: per task, how many episodes succeed, how many fail
part-way (some of the goal's predicates to achieve hold at the end, not all) and how many achieve nothing, with the
predicates that held.

Reads the per-episode records of ``tempovla eval`` (``--json`` files or ``.episodes.jsonl`` logs), which hold
``goal_final`` per episode (LIBERO's predicate functions at the episode's end). A predicate that held before the
first action (libero_10 task 8's stove starts on) is not progress: records made before ``goal_initial`` was written
get it from the simulator (the episode's initial state, then LIBERO's settle steps), one env per task.

Usage:  python tools/goal_progress.py runs/eval.json[:POLICY] [more.json ...] [--condition fixed:1]
            [--plot out.png]
"""

from __future__ import annotations

import argparse
from collections import Counter, defaultdict
from pathlib import Path


def load(spec: str, condition: str) -> list[dict]:
    """The records of ``FILE[:POLICY]`` at ``condition`` (every policy when none is named)."""
    path, _, policy = spec.partition(":") if not Path(spec).exists() else (spec, "", "")
    from tempovla.eval.episodes_log import read_records

    try:
        records = read_records(path)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    out = [r for r in records if r["condition"] == condition and (not policy or r["policy"] == policy)]
    if not out:
        whose = f" of policy {policy!r}" if policy else ""
        raise SystemExit(f"{spec}: no episodes at condition {condition!r}{whose}")
    missing = [r for r in out if "goal_final" not in r]
    if missing:
        raise SystemExit(f"{spec}: {len(missing)} episodes record no goal_final (made before tempovla recorded it)")
    return out


def fill_initial(records: list[dict]) -> None:
    """Add ``goal_initial`` where a record lacks it, from the simulator (LIBERO's fixed initial states)."""
    todo = [r for r in records if r.get("goal_initial") is None]
    if not todo:
        return
    from tempovla.sim.env import SETTLE_STEPS, init_states, make_env

    for suite, task in sorted({(r["suite"], r["task"]) for r in todo}):
        env = make_env(suite, task)
        states = init_states(suite, task)
        try:
            for r in (r for r in todo if (r["suite"], r["task"]) == (suite, task)):
                env.reset(states[r["init_state_index"] % len(states)], settle_steps=SETTLE_STEPS)
                r["goal_initial"] = list(env.goal_progress())
        finally:
            env.close()


def outcome(record: dict) -> str:
    """``success``, ``part-way`` or ``nothing``."""
    if record["success"]:
        return "success"
    todo = [f for f, i in zip(record["goal_final"], record["goal_initial"], strict=True) if not i]
    return "part-way" if any(todo) else "nothing"


def plot(by_task: dict[tuple, list[dict]], path: str | Path) -> Path:
    """Stacked bars per (policy, task): the share of episodes that succeed, fail part-way and achieve nothing."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted(by_task, key=lambda k: (k[1], k[2], k[0]))  # a task's policies side by side
    labels = [f"{task}\n{p}" if len({k[0] for k in keys}) > 1 else str(task) for p, _, task in keys]
    fig, ax = plt.subplots(figsize=(max(5.0, 0.45 * len(keys) + 2), 3.6))
    bottom = [0.0] * len(keys)
    for kind, color in (("success", "tab:green"), ("part-way", "tab:orange"), ("nothing", "tab:gray")):
        share = [100 * sum(outcome(r) == kind for r in by_task[k]) / len(by_task[k]) for k in keys]
        ax.bar(range(len(keys)), share, bottom=bottom, color=color, label=kind)
        bottom = [b + v for b, v in zip(bottom, share, strict=True)]
    ax.set_xticks(range(len(keys)), labels, fontsize=7 if len({k[0] for k in keys}) > 1 else 8)
    suites = ", ".join(sorted({k[1] for k in keys}))
    ax.set(xlabel=f"task ({suites})", ylabel="episodes (%)", ylim=(0, 100), title="Where the episodes end")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.tight_layout()
    from tempovla.eval.report import save_figure

    return save_figure(fig, path)  # whole or not at all


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", nargs="+", help="eval --json files or .episodes.jsonl logs, each optionally :POLICY")
    parser.add_argument("--condition", default="fixed:1")
    parser.add_argument("--plot", default=None, help="write the stacked-bar figure here (needs the plot extra)")
    args = parser.parse_args()
    records = [r for spec in args.results for r in load(spec, args.condition)]
    fill_initial(records)
    by_task: dict[tuple, list[dict]] = defaultdict(list)
    for r in records:
        by_task[(r["policy"], r["suite"], r["task"])].append(r)
    print("| policy | suite | task | episodes | success | part-way | nothing | predicates held when failed |")
    print("|---|---|---|---|---|---|---|---|")
    totals: dict[str, Counter] = defaultdict(Counter)
    for (policy, suite, task), rs in sorted(by_task.items()):
        counts = Counter(outcome(r) for r in rs)
        totals[policy].update(counts)
        totals[policy]["episodes"] += len(rs)
        held = Counter("".join("1" if f else "0" for f in r["goal_final"]) for r in rs if not r["success"])
        held_text = ", ".join(f"{k} x{v}" for k, v in sorted(held.items())) or "-"
        print(
            f"| {policy} | {suite} | {task} | {len(rs)} | {counts['success']} | {counts['part-way']} "
            f"| {counts['nothing']} | {held_text} |"
        )
    for policy, c in sorted(totals.items()):
        n = c["episodes"]
        print(
            f"\n{policy}: {n} episodes, success {c['success']} ({100 * c['success'] / n:.0f}%), failed part-way "
            f"{c['part-way']} ({100 * c['part-way'] / n:.0f}%), achieved nothing {c['nothing']} "
            f"({100 * c['nothing'] / n:.0f}%)"
        )
    if args.plot:
        print(f"wrote {plot(by_task, args.plot)}")


if __name__ == "__main__":
    main()
