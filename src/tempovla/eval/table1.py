"""The paper's Table 1 for our data: several ``tempovla replay --json`` results side by side, pooled, against the paper.

    tempovla study table1 REPLAY.json [REPLAY.json ...] [--plot table1.png] [--json OUT] [--per-task]

Each file is one suite's replay (``tempovla replay DATA --speeds 0.5,0.75,1,1.25,1.5,2 --json > REPLAY.json``); its
row is named by the suite its demos come from. Printed: a markdown table of success (%) with Wilson 95% intervals per
suite and speed, the pooled row (the suites' successes summed, as the paper pools its four suites), the pooled row
minus the paper's human-demo figures, and the paper's row. ``--plot``: success against the speed, a line per suite,
the pooled line and the paper's. ``--per-task``: each file's successes per task file and speed (it needs the
replay's ``--per-episode`` rows). Every file must hold the same speeds and the same re-timing mode and seed: a
pooled row over different settings would mean nothing.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tempovla.common import write_json_atomic
from tempovla.eval.metrics import wilson_interval

# TempoVLA Table 1: open-loop replay of re-timed human LIBERO demos, success (%) per speed, the four suites pooled.
PAPER_SR = {0.5: 83.0, 0.75: 92.9, 1.0: 97.6, 1.25: 92.4, 1.5: 81.6, 2.0: 67.5}


def suite_of(result: dict[str, Any]) -> str:
    """The suite a replay's demos come from (the prefix of its per-episode file names), else the dataset path."""
    names = {r["file"].split("_task")[0] for r in result.get("per_episode", []) if "_task" in r.get("file", "")}
    return names.pop() if len(names) == 1 else str(result.get("dataset", "?"))


def pool(results: list[tuple[str, dict[str, Any]]]) -> dict[str, Any]:
    """Rows per suite and the pooled row: ``{"speeds", "rows": [{"name", "cells": [{"successes", "episodes",
    "rate", "ci"}]}], "pooled": {...}, "paper": [...]}``; a one-line error on mixed speeds or settings."""
    if not results:
        raise ValueError("give at least one replay result")
    first_name, first = results[0]
    speeds = [float(s["speed"]) for s in first["speeds"]]
    for name, r in results[1:]:
        other = [float(s["speed"]) for s in r["speeds"]]
        if other != speeds:
            raise ValueError(f"{name}: speeds {other} differ from {first_name}'s {speeds}")
        for key in ("mode", "seed"):
            if r.get(key) != first.get(key):
                raise ValueError(f"{name}: {key} {r.get(key)!r} differs from {first_name}'s {first.get(key)!r}")

    def cell(k: int, n: int) -> dict[str, Any]:
        lo, hi = wilson_interval(k, n)
        return {"successes": k, "episodes": n, "rate": k / n if n else 0.0, "ci": [lo, hi]}

    rows = [{"name": name, "cells": [cell(s["successes"], s["episodes"]) for s in r["speeds"]]} for name, r in results]
    totals = [
        cell(sum(r["cells"][i]["successes"] for r in rows), sum(r["cells"][i]["episodes"] for r in rows))
        for i in range(len(speeds))
    ]
    return {
        "speeds": speeds,
        "rows": rows,
        "pooled": {"name": f"pooled, {len(rows)} suite{'s' if len(rows) > 1 else ''}", "cells": totals},
        "paper": [PAPER_SR.get(s) for s in speeds],
    }


def format_table(table: dict[str, Any]) -> str:
    def pct(c: dict[str, Any]) -> str:
        return f"{100 * c['rate']:.1f} [{100 * c['ci'][0]:.0f}, {100 * c['ci'][1]:.0f}]"

    head = "| SR (%) [95% CI] | " + " | ".join(f"{s:g}x" for s in table["speeds"]) + " |"
    lines = [head, "|---" * (len(table["speeds"]) + 1) + "|"]
    lines.append("| paper, Table 1 | " + " | ".join("-" if p is None else f"{p:.1f}" for p in table["paper"]) + " |")
    for row in [*table["rows"], table["pooled"]]:
        n = row["cells"][0]["episodes"]
        lines.append(f"| {row['name']} ({n} demos) | " + " | ".join(pct(c) for c in row["cells"]) + " |")
    diff = [
        "-" if p is None else f"{100 * c['rate'] - p:+.1f}"
        for c, p in zip(table["pooled"]["cells"], table["paper"], strict=True)
    ]
    lines.append("| pooled minus paper (points) | " + " | ".join(diff) + " |")
    return "\n".join(lines)


def per_task(result: dict[str, Any]) -> str:
    """A markdown table of one replay's successes per task file and speed (from its ``--per-episode`` rows)."""
    rows = result.get("per_episode") or []
    if not rows:
        raise ValueError("no per-episode rows: run tempovla replay with --json --per-episode")
    speeds = [float(s["speed"]) for s in result["speeds"]]
    counts: dict[str, dict[float, list[int]]] = {}
    for r in rows:
        cell = counts.setdefault(r["file"], {}).setdefault(float(r["speed"]), [0, 0])
        cell[0] += bool(r["success"])
        cell[1] += 1
    head = "| task file | " + " | ".join(f"{s:g}x" for s in speeds) + " |"
    lines = [head, "|---" * (len(speeds) + 1) + "|"]
    for name in sorted(counts):
        cells = [counts[name].get(s) for s in speeds]
        lines.append(f"| {name} | " + " | ".join("-" if c is None else f"{c[0]}/{c[1]}" for c in cells) + " |")
    return "\n".join(lines)


def plot(table: dict[str, Any], path: str | Path) -> Path:
    import matplotlib

    from tempovla.eval.report import error_bars, save_figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    s = table["speeds"]
    for row in table["rows"]:
        ax.plot(s, [100 * c["rate"] for c in row["cells"]], "o-", lw=1, ms=4, alpha=0.8, label=row["name"])
    cells = table["pooled"]["cells"]
    rate = [100 * c["rate"] for c in cells]
    err = error_bars(rate, [100 * c["ci"][0] for c in cells], [100 * c["ci"][1] for c in cells])
    label = f"{table['pooled']['name']}, 95% interval"
    ax.errorbar(s, rate, yerr=err, fmt="s-", color="black", lw=2, capsize=3, label=label)
    paper = [(x, p) for x, p in zip(s, table["paper"], strict=True) if p is not None]
    if paper:
        ax.plot([x for x, _ in paper], [p for _, p in paper], "k--", lw=1.5, label="paper (human demos)")
    ax.set(xlabel="speed s", ylabel="open-loop replay success (%)", ylim=(0, 102), title="Table 1 for our data")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)  # whole or not at all


def read_replays(paths: list[str]) -> list[tuple[str, dict[str, Any]]]:
    """``(suite, result)`` of each ``tempovla replay --json`` file; a one-line error naming a file that is not one."""
    results = []
    for p in paths:
        try:
            r = json.loads(Path(p).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{p}: not a readable replay JSON ({exc})") from None
        if not isinstance(r, dict) or not isinstance(r.get("speeds"), list):
            raise ValueError(f"{p}: no 'speeds' list in it; give the output of tempovla replay --json")
        for row in r["speeds"]:
            missing = [k for k in ("speed", "successes", "episodes") if not isinstance(row, dict) or k not in row]
            if missing:
                raise ValueError(f"{p}: a 'speeds' entry lacks {', '.join(missing)}: {row!r}")
        results.append((suite_of(r), r))
    return results


def run_table1(
    replays: list[str], *, plot_path: str | None = None, json_path: str | None = None, tasks: bool = False
) -> dict[str, Any]:
    """``tempovla study table1``: print the pooled table (and with ``tasks`` each file's successes per task), write
    the figure to ``plot_path`` and the table to ``json_path`` when given; returns the table."""
    results = read_replays(replays)
    table = pool(results)
    print(format_table(table))
    if tasks:
        for (name, r), path in zip(results, replays, strict=True):
            try:
                print(f"\n{name} ({path}), successes per task:\n{per_task(r)}")
            except ValueError as exc:
                raise ValueError(f"{path}: {exc}") from None
    if plot_path:
        print(f"plot -> {plot(table, plot_path)}")
    if json_path:
        write_json_atomic(json_path, table)
    return table
