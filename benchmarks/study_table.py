"""One markdown table of a study block from its results JSONs (``benchmarks/study.py`` writes them): per policy and
speed, success with its Wilson 95% interval, steps, the paper's Model Ratio, the paired one, Data Ratio, budget.

Usage:  python benchmarks/study_table.py runs/study_v2/table3 [--policies baseline,range_0.75-1.5,...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _f(value, spec: str = ".2f") -> str:
    return "-" if value is None else format(value, spec)


def table(folder: Path, policies: list[str] | None = None) -> str:
    files = sorted(folder.glob("*.json"))  # the episodes logs are .jsonl
    if policies:
        files = [folder / f"{name}.json" for name in policies]
    lines = [
        "| policy | speed | success (%) [95% CI] | steps | Model Ratio | paired (pairs) | Data Ratio | budget |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for path in files:
        res = json.loads(path.read_text())
        for i, r in enumerate(res["results"]):
            speed = f"{r['speed']:g}x" if r["speed"] != "dynamic" else f"dynamic ({r['condition']})"
            lo, hi = r["success_ci"]
            paired = "-" if r["model_ratio_paired"] is None else f"{r['model_ratio_paired']:.2f} ({r['n_pairs']})"
            lines.append(
                f"| {r['policy'] if i == 0 else ''} | {speed} | {100 * r['success_rate']:.0f} [{100 * lo:.0f}, "
                f"{100 * hi:.0f}] | {_f(r['steps'], '.0f')} | {_f(r['model_ratio'])} | {paired} | "
                f"{_f(r['data_ratio'])} | {r['budget']} |"
            )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path, help="a study block's folder, e.g. runs/study_v2/table3")
    ap.add_argument("--policies", help="comma-separated, in this order (default: every results JSON, sorted)")
    args = ap.parse_args()
    print(table(args.folder, args.policies.split(",") if args.policies else None))


if __name__ == "__main__":
    main()
