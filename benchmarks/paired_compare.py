"""Compare two policies' held-out episodes pair by pair: the same (suite, task, init state, noise seed) in both.

Reads the per-episode records of ``tempovla eval`` results (``--json`` files or ``.episodes.jsonl`` logs), keeps the
(task, episode) keys both have for the chosen condition, and prints each policy's success with its Wilson interval,
the discordant pairs and the exact two-sided McNemar p-value (a binomial test on the discordant pairs), at the
budget the episodes ran under and, optionally, within shorter budgets (``--within 280``): episodes are deterministic
up to any step, so success within b steps is what a run under budget b would have given.

Usage:  python benchmarks/paired_compare.py A.json[,A2.json]:policy_a B.episodes.jsonl:policy_b
            [--condition fixed:1] [--within 280,350]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tempovla.eval.metrics import mcnemar_p, wilson_interval


def episodes(spec: str) -> dict[tuple, dict]:
    """``{(suite, task, episode, condition): record}`` of one policy, from ``FILE[,FILE...]:POLICY``."""
    paths, _, policy = spec.rpartition(":")
    out: dict[tuple, dict] = {}
    for path in paths.split(","):
        text = Path(path).read_text()
        if path.endswith(".jsonl"):
            records = [json.loads(line) for line in text.splitlines()[1:] if line.strip()]
        else:
            records = json.loads(text)["per_episode"]
        mine = [r for r in records if r["policy"] == policy]
        if not mine:
            raise SystemExit(f"{path}: no episodes of policy {policy!r}")
        out.update({(r["suite"], r["task"], r["episode"], r["condition"]): r for r in mine})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", help="FILE[,FILE...]:POLICY (several files: their episodes together)")
    ap.add_argument("b", help="FILE[,FILE...]:POLICY")
    ap.add_argument("--condition", default="fixed:1")
    ap.add_argument("--within", default="", help="also compare within these budgets (comma-separated steps)")
    args = ap.parse_args()
    a, b = episodes(args.a), episodes(args.b)
    keys = sorted(k for k in a.keys() & b.keys() if k[3] == args.condition)
    if not keys:
        raise SystemExit(f"no common episodes at condition {args.condition!r}")
    budgets = [None] + [int(x) for x in args.within.split(",") if x.strip()]
    print(f"{len(keys)} paired episodes at {args.condition} ({args.a} vs {args.b})")
    for limit in budgets:

        def ok(r: dict, limit: int | None = limit) -> bool:
            return bool(r["success"]) and (limit is None or r["steps"] <= limit)

        sa, sb = sum(ok(a[k]) for k in keys), sum(ok(b[k]) for k in keys)
        only_a = sum(ok(a[k]) and not ok(b[k]) for k in keys)
        only_b = sum(ok(b[k]) and not ok(a[k]) for k in keys)
        label = "as run" if limit is None else f"within {limit} steps"
        cells = []
        for s in (sa, sb):
            lo, hi = wilson_interval(s, len(keys))
            cells.append(f"{100 * s / len(keys):.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]")
        print(
            f"  {label:>18}: A {cells[0]}  B {cells[1]}  only A {only_a}, only B {only_b}, "
            f"exact McNemar p = {mcnemar_p(only_a, only_b):.3f}"
        )


if __name__ == "__main__":
    main()
