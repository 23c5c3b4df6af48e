"""Render evaluation results: a markdown table like the paper's Table 3, and plots (matplotlib, extra ``[plot]``)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tempovla.common import atomic_path, format_speed, write_json_atomic  # noqa: F401 - write_json_atomic re-exported
from tempovla.data.obs_names import inputs_text


def _fmt(value, spec: str = ".2f", none: str = "-") -> str:
    return none if value is None else format(value, spec)


def _ci_text(row: dict) -> str:
    ci = row.get("success_ci")
    return f" [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]" if ci else ""


def markdown_table(results: dict) -> str:
    """One row per (policy, condition): success with its Wilson 95% interval, steps, budget, the paper's Model Ratio
    (with its gap to the Data Ratio), the paired Model Ratio over the initial states that succeed at both 1x and s
    (with the number of pairs), Data Ratio, controller gap; dynamic rows show the realised (paired) speed-up and the
    scheduler's faults. Rows with episodes whose initial state a training demonstration started from are marked."""
    lines = [
        "| policy | inputs | speed | success (%) [95% CI] | episodes | steps | budget | Model Ratio | paired (pairs) "
        "| Data Ratio | gap pos (m) | gap rot (rad) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    overlapping, raised = [], []
    for r in results["results"]:
        speed = "dynamic (" + r["condition"] + ")" if r["speed"] == "dynamic" else f"{format_speed(r['speed'])}x"
        mr = r["model_ratio"]
        dr = r["data_ratio"]
        mr_text = _fmt(mr)
        if mr is not None and dr is not None and r["speed"] != 1.0:
            mr_text += f" ({mr - dr:+.2f})"
        paired = r.get("model_ratio_paired")
        paired_text = "-" if paired is None else f"{paired:.2f} ({r.get('n_pairs', 0)})"
        if r.get("train_eval_overlap"):
            overlapping.append(r)
            speed += " *"
        if r.get("errors"):
            raised.append(r)
            speed += " !"
        lines.append(
            f"| {r['policy']} | {inputs_text(r['inputs']) if r.get('inputs') else '-'} | {speed} "
            f"| {100 * r['success_rate']:.1f}{_ci_text(r)} | {r['episodes']} "
            f"| {_fmt(r['steps'], '.0f')} | {_fmt(r.get('budget'), 'd')} | {mr_text} | {paired_text} | {_fmt(dr)} "
            f"| {_fmt(r['controller_gap_pos'], '.4f')} | {_fmt(r['controller_gap_rot'], '.4f')} |"
        )
    longer = [r for r in results["results"] if r.get("within_reference_budget")]
    if longer:
        lines += ["", "Within LIBERO's own budget (the same episodes; those that finished within it):", ""]
        lines += ["| policy | speed | budget | success (%) [95% CI] |", "|---|---|---|---|"]
        for r in longer:
            w = r["within_reference_budget"]
            speed = r["condition"] if r["speed"] == "dynamic" else f"{format_speed(r['speed'])}x"
            lo, hi = w["success_ci"]
            lines.append(
                f"| {r['policy']} | {speed} | {w['budget']} | {100 * w['success_rate']:.1f} "
                f"[{100 * lo:.0f}, {100 * hi:.0f}] ({w['successes']}/{r['episodes']}) |"
            )
    partial = [r for r in results["results"] if r.get("goal_partial")]
    if partial:
        # only where some episode failed half-way: a one-predicate goal is all or nothing, the rate says it all
        lines += ["", "Goal progress (the goal's predicates holding at the episode's end):", ""]
        lines += ["| policy | speed | predicates held (%) | failed part-way (%) |", "|---|---|---|---|"]
        for r in partial:
            speed = r["condition"] if r["speed"] == "dynamic" else f"{format_speed(r['speed'])}x"
            lines.append(
                f"| {r['policy']} | {speed} | {100 * r['goal_progress']:.1f} | {100 * r['goal_partial']:.1f} |"
            )
    for r in (r for r in results["results"] if r["speed"] == "dynamic"):
        lines.append("")
        speedup = (
            f"realised speed-up {_fmt(r['realised_speedup'])}x over its 1x row (paired, {r.get('n_pairs', 0)} "
            "initial states)"
            if r.get("realised_speedup") is not None
            else "no realised speed-up (no initial state succeeded both here and in a 1x row of this policy in the "
            "run; tempovla compare pairs it with another run's 1x row)"
        )
        lines.append(
            f"{r['policy']} with {r['condition']}: {speedup}, mean commanded speed "
            f"{_fmt(r['mean_commanded_speed'])}, scheduler faults {r.get('scheduler_faults', 0)}"
            + (
                f" (the first: {r['scheduler_first_error']}; each chunk that failed ran at the fallback speed)."
                if r.get("scheduler_first_error")
                else "."
            )
            + _time_at_speed_text(r.get("time_at_speed"))
        )
    if raised:
        # an episode that raised counts as a failure: say so, or a broken policy reads as a weak one
        lines.append("")
        lines.append(
            "! episodes that raised, counted as failures (tracebacks in the episodes log, `error_trace`): "
            + "; ".join(
                f"{r['policy']} {r['condition']}: {r['errors']} of {r['episodes']} (the first: {r.get('first_error')})"
                for r in raised
            )
            + "."
        )
    if overlapping:
        lines.append("")
        lines.append(
            "\\* not held out: "
            + "; ".join(
                f"{r['policy']} {r['condition']}: {r['train_eval_overlap']} of {r['episodes']} episodes start from "
                "an initial state a training demonstration started from"
                for r in overlapping
            )
            + "."
        )
    return "\n".join(lines)


def save_figure(fig, path: str | os.PathLike, *, dpi: int = 120) -> Path:
    """Write a matplotlib figure whole or not at all (a temporary beside ``path``, then a rename; the format from
    ``path``'s suffix), close it, and return ``path``."""
    import matplotlib.pyplot as plt

    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return path


def _time_at_speed_text(shares: dict[str, float] | None) -> str:
    if not shares:
        return ""
    return " Time at each speed: " + ", ".join(f"{s}x {100 * v:.0f}%" for s, v in shares.items()) + "."


def error_bars(values: Sequence[float], lows: Sequence[float], highs: Sequence[float]) -> list[list[float]]:
    """matplotlib's ``yerr`` of an interval around each value: ``[below, above]``, never negative. At 0 or n successes
    round-off can put a Wilson bound a hair past the point (0 of 3: low 5.6e-17; 10 of 10: high 0.99...9), and
    matplotlib refuses a negative bar."""
    return [
        [max(0.0, v - lo) for v, lo in zip(values, lows, strict=True)],
        [max(0.0, hi - v) for v, hi in zip(values, highs, strict=True)],
    ]


def plot_speed_curves(results: dict, path: str | os.PathLike) -> Path:
    """Success rate (with its 95% interval) and Model Ratio (the paper's and the paired one) against the commanded
    speed, one line per policy, with the ideal diagonal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_sr, ax_mr) = plt.subplots(1, 2, figsize=(10, 4))
    for name in dict.fromkeys(r["policy"] for r in results["results"]):
        rows = [r for r in results["results"] if r["policy"] == name and r["speed"] != "dynamic"]
        s = [r["speed"] for r in rows]
        sr = [100 * r["success_rate"] for r in rows]
        # the Wilson 95% interval as error bars: with 20 episodes a cell's interval spans some 40 points
        cis = [r.get("success_ci") or (r["success_rate"], r["success_rate"]) for r in rows]
        err = error_bars(sr, [100 * lo for lo, _ in cis], [100 * hi for _, hi in cis])
        ax_sr.errorbar(s, sr, yerr=err, fmt="o-", capsize=3, label=f"{name} (95% interval)")
        mr = [(r["speed"], r["model_ratio"]) for r in rows if r["model_ratio"] is not None]
        if mr:
            ax_mr.plot(*zip(*mr, strict=True), "o-", label=f"{name} (Model Ratio)")
        paired = [(r["speed"], r["model_ratio_paired"]) for r in rows if r.get("model_ratio_paired") is not None]
        if paired:
            ax_mr.plot(*zip(*paired, strict=True), "s--", ms=4, alpha=0.8, label=f"{name} (paired Model Ratio)")
        dr = [(r["speed"], r["data_ratio"]) for r in rows if r["data_ratio"] is not None]
        if dr:
            ax_mr.plot(*zip(*dr, strict=True), "x:", alpha=0.6, label=f"{name} (Data Ratio)")
        for r in results["results"]:
            if r["policy"] == name and r["speed"] == "dynamic" and r.get("realised_speedup"):
                ax_sr.axhline(100 * r["success_rate"], ls="--", lw=1, color="gray")
                ax_sr.annotate(
                    f"{name} {r['condition']}", (min(s) if s else 1, 100 * r["success_rate"]), fontsize=8, va="bottom"
                )
    lim = [0, max([r["speed"] for r in results["results"] if r["speed"] != "dynamic"] + [1.5]) * 1.1]
    ax_mr.plot(lim, lim, "k--", lw=1, label="ideal (ratio = speed)")
    ax_sr.set(xlabel="commanded speed", ylabel="success rate (%)", ylim=(0, 102), title="Success rate")
    ax_mr.set(xlabel="commanded speed", ylabel="realised speed ratio", xlim=lim, ylim=lim, title="Model Ratio")
    ax_sr.legend(fontsize=8)
    ax_mr.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_dynamic_speeds(per_episode: list[dict], path: str | os.PathLike, max_episodes: int = 6) -> Path | None:
    """Commanded speed over time for dynamic-scheduler episodes (first successes, then others)."""
    eps = [e for e in per_episode if not e["condition"].startswith("fixed:") and e.get("step_speeds")]
    if not eps:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eps = sorted(eps, key=lambda e: not e["success"])[:max_episodes]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for e in eps:
        ax.step(
            np.arange(len(e["step_speeds"])),
            e["step_speeds"],
            where="post",
            alpha=0.8,
            label=f"{e['policy']} task {e['task']} ep {e['episode']} ({'ok' if e['success'] else 'fail'})",
        )
    ax.set(xlabel="environment step", ylabel="commanded speed", title="Dynamic speed schedule")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_motion_trails(per_episode: list[dict], path: str | os.PathLike, *, task: int | None = None) -> Path | None:
    """End-effector paths of one task's first episode at every condition, coloured by commanded speed (the paper's
    Figure 1c)."""
    eps = [e for e in per_episode if e.get("path") and (task is None or e["task"] == task)]
    if not eps:
        return None
    task = eps[0]["task"] if task is None else task
    chosen = {}
    for e in eps:
        if e["task"] == task and e["episode"] == eps[0]["episode"]:
            chosen.setdefault((e["policy"], e["condition"]), e)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    fig, axes = plt.subplots(1, len(chosen), figsize=(3 * len(chosen), 3.2), squeeze=False)
    speeds = [s for e in chosen.values() for s in e["step_speeds"]]
    norm = plt.Normalize(min(speeds, default=0.5), max(speeds, default=1.5))
    for ax, ((policy, cond), e) in zip(axes[0], chosen.items(), strict=True):
        xyz = np.asarray(e["path"])
        seg = np.stack([xyz[:-1, [0, 2]], xyz[1:, [0, 2]]], axis=1)
        lc = LineCollection(seg, cmap="coolwarm", norm=norm)
        lc.set_array(np.asarray(e["step_speeds"][: len(seg)]))
        ax.add_collection(lc)
        ax.plot(xyz[::5, 0], xyz[::5, 2], ".", ms=2, color="k")  # one dot every 5 steps: spacing shows the pace
        ax.autoscale()
        ax.set_title(f"{policy}\n{cond} ({'ok' if e['success'] else 'fail'}, {e['steps']} steps)", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(lc, ax=axes[0].tolist(), label="commanded speed", shrink=0.8)
    return save_figure(fig, path)
