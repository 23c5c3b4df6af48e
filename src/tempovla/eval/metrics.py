"""The paper's metrics from per-episode records: pure functions, numpy and the standard library only.

A row per (policy, condition), from the episodes of that cell:

* ``success_rate`` in [0, 1] with ``success_ci``, its Wilson 95% score interval (:func:`wilson_interval`);
* ``steps``: mean episode length over the successes;
* ``model_ratio``: the paper's Model Ratio, ``Steps_1x / Steps_s`` with each mean over that cell's own successes;
* ``model_ratio_paired`` and ``n_pairs``: the same ratio over the (suite, task, episode) pairs, the same initial
  state and noise seed, that succeed at both 1x and s (:func:`paired_ratio`). Two cells' successes are different
  episode sets, and the harder initial states succeed less often at some speeds than at others; pairing takes that
  difference out of the ratio;
* ``data_ratio``: the realised VSTA ratio of the policy's training data at s (given, not computed here);
* ``budget``: the step budget of the row's episodes (the rule: :func:`tempovla.control.rollout.step_budget`);
* ``within_reference_budget``: only where the row ran under a longer budget than the reference one (LIBERO's own,
  when ``--max-steps`` raised it): the successes that finished within the reference budget, with their rate and
  interval. Episodes are deterministic, so this is the row that a run under the reference budget would have given;
* ``train_eval_overlap``: episodes whose initial state a training demonstration started from (None: not known);
* ``goal_progress``: where the episodes record their goal predicates (LIBERO's env does), the mean share of the
  goal's predicates to achieve (not holding at the start) that hold at the episode's end, and ``goal_partial``, the
  share of episodes that failed with some but not all of them holding: a two-step libero_10 task that fails
  half-way shows here, not in ``success_rate`` (None: no episode records them; :func:`goal_progress`);
* for dynamic rows ``realised_speedup``, the paired ratio against the same policy's 1x row (and its ``n_pairs``),
  ``mean_commanded_speed``, ``time_at_speed`` and the scheduler's faults.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from tempovla.common import format_speed

#: z of a two-sided 95% interval.
Z95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion, ``(low, high)`` in [0, 1]; ``(0, 1)`` when ``n == 0``.

    Unlike the normal approximation it stays inside [0, 1] and is not degenerate at 0 or n successes
    (10 of 10 gives about (0.72, 1.0), not (1.0, 1.0)).
    """
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def mcnemar_p(only_a: int, only_b: int) -> float:
    """Exact two-sided McNemar p-value of paired successes: twice the smaller binomial(n, 1/2) tail of the
    discordant pairs (``only_a``: pairs only A solved, ``only_b``: only B), capped at 1."""
    if only_a < 0 or only_b < 0:
        raise ValueError(f"discordant pair counts must be >= 0, got {only_a}, {only_b}")
    n = only_a + only_b
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(only_a, only_b) + 1)) / 2**n
    return min(1.0, 2 * tail)


def pair_key(episode: Mapping) -> tuple:
    """What makes two episodes of different conditions a pair: the same suite, task and episode index, that is the
    same initial state and the same policy-noise seed (past a task's 50 states, episodes 50 apart share a state but
    not a seed, and are different pairs)."""
    return episode["suite"], episode["task"], episode["episode"]


def paired_ratio(reference: Sequence[Mapping], other: Sequence[Mapping]) -> tuple[float | None, int]:
    """``(mean reference steps / mean other steps, n_pairs)`` over the pairs (:func:`pair_key`) that succeed in both;
    ``(None, 0)`` when no pair does."""
    ref = {pair_key(e): e["steps"] for e in reference if e["success"]}
    both = [(ref[pair_key(e)], e["steps"]) for e in other if e["success"] and pair_key(e) in ref]
    if not both:
        return None, 0
    a, b = np.asarray(both, dtype=np.float64).T
    return float(a.mean() / b.mean()), len(both)


def time_at_speed(episodes: Sequence[Mapping]) -> dict[str, float] | None:
    """Share of the executed steps at each commanded speed, over episodes, slowest first
    (``{"0.75": 0.25, ..., "1.5": 0.58}``); None when the records carry no per-step speeds (``record_path=False``)."""
    speeds = [s for e in episodes for s in e.get("step_speeds") or ()]
    if not speeds:
        return None
    values, counts = np.unique(np.asarray(speeds, dtype=np.float64), return_counts=True)
    shares: dict[str, float] = {}
    for v, c in zip(values, counts, strict=True):  # speeds that spell alike (1 and 1.00001) share one key
        key = format_speed(v)
        shares[key] = shares.get(key, 0.0) + float(c) / len(speeds)
    return shares


def goal_progress(episodes: Sequence[Mapping]) -> tuple[float | None, float | None]:
    """(mean share of the goal's predicates to achieve that hold at the end, share of episodes that ended with some
    but not all of them holding) over the episodes that record ``goal_final``; (None, None) when none does.

    A predicate to achieve is one that did not hold before the first action (``goal_initial``; libero_10 task 8's
    stove starts on, so its ``turnon`` is not progress); an episode without ``goal_initial`` counts them all;
    one whose every predicate held at the start is left out."""
    shares = []
    for e in episodes:
        final = e.get("goal_final")
        if not final:
            continue
        initial = e.get("goal_initial") or [False] * len(final)
        todo = [f for f, i in zip(final, initial, strict=True) if not i]
        if todo:
            shares.append(sum(todo) / len(todo))
    if not shares:
        return None, None
    return float(np.mean(shares)), float(np.mean([0.0 < x < 1.0 for x in shares]))


def _mean(values: Iterable) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def _budget(eps: Sequence[Mapping]) -> int | None:
    budgets = {e["budget"] for e in eps if e.get("budget") is not None}
    return budgets.pop() if len(budgets) == 1 else None


def _data_ratio(ratios: Mapping[float, float | None], speed: float | str, *, known: bool) -> float | None:
    """The row's Data Ratio: the policy's own (None for a speed it was not trained at, and for a served policy,
    whose training data the evaluator does not see); 1 at 1x when no ratios were given at all."""
    if speed == "dynamic":
        return None
    if not known:
        return 1.0 if speed == 1.0 else None
    return ratios.get(speed)


def _within_budget(eps: Sequence[Mapping], reference: int | None) -> dict | None:
    """Success within the ``reference`` budget of episodes that ran under a longer one; None if none did."""
    budget = _budget(eps)
    if reference is None or budget is None or budget <= reference:
        return None
    n_ok = sum(bool(e["success"]) and e["steps"] <= reference for e in eps)
    return {
        "budget": int(reference),
        "successes": n_ok,
        "success_rate": n_ok / len(eps),
        "success_ci": list(wilson_interval(n_ok, len(eps))),
    }


def aggregate(
    per_episode: list[dict],
    policies: Sequence[str],
    speeds: Sequence[float],
    schedulers: Sequence[str],
    data_ratios: Mapping[str, Mapping[float, float | None]] | None = None,
    reference_budgets: Mapping[str, int] | None = None,
) -> list[dict]:
    """Rows of the results table from per-episode records (see the module docstring), in table order: per policy,
    the fixed speeds, then the schedulers; cells without episodes are left out.

    ``data_ratios[policy][speed]`` is the realised VSTA ratio of that policy's training data (None: not known).
    ``reference_budgets[condition]`` is the budget of that condition under the reference (LIBERO's) 1x budget.
    """
    rows = []
    for name in policies:
        ratios = (data_ratios or {}).get(name, {})
        fixed = [(f"fixed:{format_speed(s)}", float(s)) for s in speeds]
        conditions = fixed + [(spec, "dynamic") for spec in schedulers]
        cells = {
            cond: [e for e in per_episode if e["policy"] == name and e["condition"] == cond] for cond, _ in conditions
        }
        one_x = cells.get("fixed:1", [])
        one_x_wins = [e["steps"] for e in one_x if e["success"]]
        one_x_steps = float(np.mean(one_x_wins)) if one_x_wins else None
        for cond, speed in conditions:
            eps = cells[cond]
            if not eps:
                continue
            wins = [e for e in eps if e["success"]]
            steps = float(np.mean([e["steps"] for e in wins])) if wins else None
            lo, hi = wilson_interval(len(wins), len(eps))
            progress, partial = goal_progress(eps)
            paired, n_pairs = paired_ratio(one_x, eps) if one_x else (None, 0)
            seen = [e.get("seen_in_training") for e in eps]
            per_suite = {}
            for suite in sorted({e["suite"] for e in eps}):
                se = [e for e in eps if e["suite"] == suite]
                n_ok = sum(e["success"] for e in se)
                per_suite[suite] = {
                    "success_rate": n_ok / len(se),
                    "success_ci": list(wilson_interval(n_ok, len(se))),
                    "episodes": len(se),
                }
            row = {
                "policy": name,
                "condition": cond,
                "speed": speed,
                "episodes": len(eps),
                "successes": len(wins),
                "success_rate": len(wins) / len(eps),
                "success_ci": [lo, hi],
                "steps": steps,
                "model_ratio": one_x_steps / steps if one_x_steps and steps else None,
                "model_ratio_paired": paired,
                "n_pairs": n_pairs,
                "data_ratio": _data_ratio(ratios, speed, known=data_ratios is not None),
                "budget": _budget(eps),
                "train_eval_overlap": None if any(s is None for s in seen) else int(sum(seen)),
                "controller_gap_pos": _mean(e["controller_gap_pos"] for e in eps),
                "controller_gap_rot": _mean(e["controller_gap_rot"] for e in eps),
                "clipped_fraction": _mean(e["clipped_fraction"] for e in eps),
                "mean_commanded_speed": _mean(e["mean_speed"] for e in eps),
                "errors": sum(e["error"] is not None for e in eps),
                "first_error": next((e["error"] for e in eps if e["error"] is not None), None),
                "per_suite": per_suite,
                "goal_progress": progress,
                "goal_partial": partial,
                "within_reference_budget": _within_budget(eps, (reference_budgets or {}).get(cond)),
            }
            if speed == "dynamic":
                faults = [e["scheduler"].get("fault_count", 0) for e in eps]
                row["realised_speedup"] = paired
                row["scheduler_faults"] = int(sum(faults)) + sum(e["scheduler_errors"] for e in eps)
                row["scheduler_first_error"] = next(
                    (e["scheduler_first_error"] for e in eps if e.get("scheduler_first_error")), None
                )
                row["scheduler_blocked_s"] = float(sum(e["scheduler"].get("blocked_s", 0.0) for e in eps))
                row["time_at_speed"] = time_at_speed(eps)
            rows.append(row)
    return rows
