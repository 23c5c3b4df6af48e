"""Compare two arms' held-out episodes pair by pair: the same (suite, task, init state, noise seed) in both.

An arm is a policy at a condition: ``FILE[,FILE...]:POLICY[@CONDITION]`` (the condition as ``tempovla eval`` writes
it, ``fixed:1``, ``fixed:1.5``, ``phase``; default ``--condition``), so the same command compares two policies at one
speed or one policy at two conditions (a scheduler against 1x). Reads the per-episode records of ``tempovla eval``
results (``--json`` files or ``.episodes.jsonl`` logs), keeps the (suite, task, episode) keys both arms have, and
prints each arm's success with its Wilson interval, the paired difference with its 95% interval (Wald, on the
discordant pairs), the discordant pairs and the exact two-sided McNemar p-value, and the paired speed ratio (A's
mean steps over B's, on the pairs both succeed: B's realised speed relative to A), at the budget the episodes ran
under and, optionally, within shorter budgets (``--within 280``): episodes are deterministic up to any step, so
success within b steps is what a run under budget b would have given. Replicates (training seeds, each evaluated on the
same episodes) pool as ``ARM+ARM``: the i-th part of A is paired with the i-th part of B, episode by episode.
The condition ``*`` takes every condition of the arm, paired condition by condition (two schemes over all the speeds
both were evaluated at, as the paper's Table 2 averages them); a pattern such as ``fixed:*`` takes the conditions it
matches (every fixed speed, not a scheduler's row).

Usage:  tempovla compare A.json[,A2.json]:policy_a B.episodes.jsonl:policy_b
            [--condition fixed:1] [--within 280,350]
        tempovla compare R.json:tempo@fixed:1 R.json:tempo@phase
        tempovla compare S0.json:a0+S1.json:a1 S0.json:b0+S1.json:b1     (two training seeds)
        tempovla compare SP.json,OB.json:text@* SP2.json,OB2.json:modulation@*   (all speeds)
        tempovla compare R.json:text@fixed:* R.json:modulation@fixed:*   (fixed speeds only)
"""

from __future__ import annotations

import fnmatch
import math

from tempovla.eval.episodes_log import read_records
from tempovla.eval.metrics import Z95, mcnemar_p, pair_key, wilson_interval

#: the condition that takes every condition of an arm (``FILE:POLICY@*``); a condition with it is a pattern
ALL_CONDITIONS = "*"


def split_arm(spec: str, default_condition: str) -> tuple[list[str], str, str]:
    """``FILE[,FILE...]:POLICY[@CONDITION]`` -> (files, policy, condition)."""
    head, sep, condition = spec.partition("@")
    paths, colon, policy = head.rpartition(":")
    if not colon or not paths or not policy:
        raise ValueError(f"bad arm {spec!r}: expected FILE[,FILE...]:POLICY[@CONDITION]")
    return paths.split(","), policy, (condition if sep else default_condition)


def episodes(spec: str, default_condition: str = "fixed:1") -> dict[tuple, dict]:
    """``{(suite, task, episode): record}`` of one arm (a policy at one condition), from its spec; replicates
    (``ARM+ARM``) are keyed ``(i, suite, task, episode)``, i the replicate's place; a condition pattern (``*``,
    every condition, or ``fixed:*``, every fixed speed) keys ``(condition, suite, task, episode)``, so two such
    arms pair at each condition they share."""
    if "+" in spec:
        parts = enumerate(spec.split("+"))
        return {(i, *key): r for i, part in parts for key, r in episodes(part, default_condition).items()}
    paths, policy, condition = split_arm(spec, default_condition)
    every = ALL_CONDITIONS in condition  # a pattern: every condition it matches, paired condition by condition
    out: dict[tuple, dict] = {}
    source: dict[tuple, str] = {}
    for path in paths:
        records = read_records(path)
        mine = [r for r in records if r["policy"] == policy]
        if not mine:
            raise ValueError(f"{path}: no episodes of policy {policy!r}")
        for r in mine:
            if not (fnmatch.fnmatchcase(r["condition"], condition) if every else r["condition"] == condition):
                continue
            key = (r["condition"], *pair_key(r)) if every else pair_key(r)
            if key in source:
                # two runs of one episode in one arm (two training seeds, or a results JSON beside its own
                # episodes log) would silently keep the last: replicates pool as ARM+ARM
                raise ValueError(
                    f"{spec}: episode {key} is in both {source[key]} and {path}; an arm's files must hold "
                    "different episodes (pool replicates as ARM+ARM)"
                )
            out[key], source[key] = r, path
    if not out:
        raise ValueError(f"{spec}: no episodes of policy {policy!r} at condition {condition!r}")
    return out


def paired_difference(only_a: int, only_b: int, n: int) -> tuple[float, float, float]:
    """A's success minus B's over n pairs, with its Wald 95% interval from the discordant pairs (fractions)."""
    d = (only_a - only_b) / n
    var = (only_a + only_b - (only_a - only_b) ** 2 / n) / n**2
    half = Z95 * math.sqrt(max(var, 0.0))
    return d, d - half, d + half


def compare(a: dict[tuple, dict], b: dict[tuple, dict], limit: int | None = None) -> dict:
    """Paired figures of two arms over their common keys, success counted within ``limit`` steps (None: as run)."""
    keys = sorted(a.keys() & b.keys())

    def ok(r: dict) -> bool:
        return bool(r["success"]) and (limit is None or r["steps"] <= limit)

    n = len(keys)
    only_a = sum(ok(a[k]) and not ok(b[k]) for k in keys)
    only_b = sum(ok(b[k]) and not ok(a[k]) for k in keys)
    both = [k for k in keys if ok(a[k]) and ok(b[k])]
    ratio = None
    if both:
        ratio = sum(a[k]["steps"] for k in both) / sum(b[k]["steps"] for k in both)
    d, lo, hi = paired_difference(only_a, only_b, n) if n else (0.0, 0.0, 0.0)
    return {
        "pairs": n,
        "success_a": sum(ok(a[k]) for k in keys),
        "success_b": sum(ok(b[k]) for k in keys),
        "only_a": only_a,
        "only_b": only_b,
        "p": mcnemar_p(only_a, only_b),
        "difference": (d, lo, hi),
        "speed_ratio_b": ratio,
        "both_succeed": len(both),
    }


def run(a_spec: str, b_spec: str, condition: str = "fixed:1", within: str = "") -> list[str]:
    """The printed lines of ``tempovla compare A B [--condition C] [--within B1,B2]``: the pair count, then one line
    per budget (as run, then each of ``within``)."""
    a, b = episodes(a_spec, condition), episodes(b_spec, condition)
    n = len(a.keys() & b.keys())
    if not n:
        raise ValueError(f"no common episodes of {a_spec} and {b_spec}")
    budgets = [None] + [int(x) for x in within.split(",") if x.strip()]
    lines = [f"{n} paired episodes (A {a_spec} vs B {b_spec}; default condition {condition})"]
    for limit in budgets:
        r = compare(a, b, limit)
        label = "as run" if limit is None else f"within {limit} steps"
        cells = []
        for s in (r["success_a"], r["success_b"]):
            lo, hi = wilson_interval(s, n)
            cells.append(f"{100 * s / n:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]")
        d, lo, hi = r["difference"]
        speed = "-" if r["speed_ratio_b"] is None else f"{r['speed_ratio_b']:.2f} ({r['both_succeed']} pairs)"
        lines.append(
            f"  {label:>18}: A {cells[0]}  B {cells[1]}  A - B {100 * d:+.0f} [{100 * lo:+.0f}, {100 * hi:+.0f}]  "
            f"only A {r['only_a']}, only B {r['only_b']}, exact McNemar p = {r['p']:.3f}  B's speed vs A {speed}"
        )
    return lines
