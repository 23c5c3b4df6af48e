"""tools/trace_steps.py, run as a user would on the real simulator: each skill and primitive call of an expert
episode with its first step and its length, nested by depth."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("libero.libero", reason="needs the sim extra: pip install -e '.[sim]'")

pytestmark = pytest.mark.sim
SCRIPT = Path(__file__).resolve().parents[1] / "tools" / "trace_steps.py"
LINE = re.compile(r"^(?P<indent> *)(?P<name>\S+) +from step +(?P<first>\d+) +(?P<steps>\d+) steps$")


def test_a_capped_episode_is_traced_call_by_call_within_its_skill() -> None:
    cmd = [sys.executable, str(SCRIPT), "--suite", "libero_object", "--task", "0", "--seed", "0", "--attempts", "0"]
    out = subprocess.run([*cmd, "--max-steps", "60", "--min-steps", "0"], capture_output=True, text=True, check=True)
    head, *lines = out.stdout.splitlines()
    assert head == "libero_object task 0, seed 0 attempt 0: failure (step budget) in 60 steps (cap 60)"
    calls = [LINE.match(line) for line in lines]
    assert all(calls), lines
    rows = [(len(m["indent"]) // 2, m["name"], int(m["first"]), int(m["steps"])) for m in calls]
    assert rows[0] == (1, "pick_place", 0, 60)  # the plan's one skill holds the whole capped episode
    # every call lies inside the call above it (the nearest shallower line before it), in step order
    for i, (depth, name, first, steps) in enumerate(rows[1:], start=1):
        parent = next(r for r in reversed(rows[:i]) if r[0] < depth)
        assert parent[0] == depth - 1 and parent[2] <= first and first + steps <= parent[2] + parent[3], (name, parent)
    assert [r[2] for r in rows] == sorted(r[2] for r in rows)


def test_a_bad_argument_is_one_line() -> None:
    bad = subprocess.run([sys.executable, str(SCRIPT), "--min-steps", "-1"], capture_output=True, text=True)
    assert bad.returncode != 0 and bad.stderr.strip() == "--min-steps must be >= 0, got -1"
