"""``tempovla demo --quick`` end to end in a subprocess (slow: a few minutes on 2 cores), then run again: the second run
reuses the data, the runs and every finished episode, and writes the same results."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("libero.libero", reason="needs the sim extra: pip install -e '.[sim]'")
pytest.importorskip("torch", reason="needs the policy extra: pip install -e '.[policy]'")

pytestmark = [pytest.mark.slow, pytest.mark.sim, pytest.mark.policy]

TIMING = ("wall_s", "policy_s", "scheduler_s")


def _demo(out: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    cmd = [sys.executable, "-m", "tempovla.cli", "demo", "--quick", "--out", str(out)]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1800, check=True)


def test_demo_quick_end_to_end_and_resumed(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    first = _demo(out)
    res = json.loads((out / "eval.json").read_text())
    rows = {(r["policy"], r["condition"]): r for r in res["results"]}
    assert set(rows) == {
        ("tempo", "fixed:0.5"),
        ("tempo", "fixed:1"),
        ("tempo", "fixed:1.5"),
        ("tempo", "phase"),
        ("baseline", "fixed:1"),
    }
    # 2 tasks x 2 episodes per row, on fixed initial states 0-1 that no demonstration started from
    assert all(r["episodes"] == 4 and r["train_eval_overlap"] == 0 for r in rows.values())
    # --quick evaluates under LIBERO's own budget (the full demo under the pace-matched one: test_eval_demo.py)
    assert rows[("tempo", "phase")]["budget"] == rows[("tempo", "fixed:1")]["budget"] == 280
    assert rows[("tempo", "fixed:0.5")]["budget"] == 560
    assert all(r["within_reference_budget"] is None for r in rows.values())
    assert res["protocol"]["settle_steps"] == 10 and res["demo"]["timings"]["total_s"] > 0
    summary = (out / "SUMMARY.md").read_text()
    assert "evaluated on held-out initial states: 0 episodes overlap the training data" in summary
    assert "paired Model Ratio" in summary and "| tempo | dynamic (phase) |" in summary
    log = (out / "eval.episodes.jsonl").read_text().splitlines()
    assert json.loads(log[0])["format"] == "tempovla.eval.episodes" and len(log) == 1 + 5 * 4
    assert "[3/3]" in first.stdout

    _demo(out)  # everything is reused: data, runs, and every episode from the log
    again = json.loads((out / "eval.json").read_text())

    def strip(eps):
        return [{k: v for k, v in e.items() if k not in TIMING} for e in eps]

    assert strip(again["per_episode"]) == strip(res["per_episode"])
    assert len((out / "eval.episodes.jsonl").read_text().splitlines()) == len(log)
