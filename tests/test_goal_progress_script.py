"""tools/goal_progress.py: success, part-way and nothing per task, initial predicates not counted."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

from test_eval_aggregate import ep

ROOT = Path(__file__).resolve().parents[1]


def test_failures_are_split_into_part_way_and_nothing_per_task(tmp_path: Path) -> None:
    two = [
        {**ep("a", "fixed:1", True, 300, episode=0), "goal_final": [True, True], "goal_initial": [False, False]},
        {**ep("a", "fixed:1", False, 520, episode=1), "goal_final": [True, False], "goal_initial": [False, False]},
        {**ep("a", "fixed:1", False, 520, episode=2), "goal_final": [False, False], "goal_initial": [False, False]},
    ]
    # a stove on from the start (libero_10 task 8): its predicate holding at the end is no progress
    stove = {**ep("a", "fixed:1", False, 520, task=8, episode=0), "goal_final": [False, False, True]}
    stove["goal_initial"] = [False, False, True]
    path = tmp_path / "eval.json"
    path.write_text(json.dumps({"per_episode": [*two, stove]}))
    out = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "goal_progress.py"), str(path)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "| a | libero_object | 0 | 3 | 1 | 1 | 1 | 00 x1, 10 x1 |" in out
    assert "| a | libero_object | 8 | 1 | 0 | 0 | 1 | 001 x1 |" in out
    assert "a: 4 episodes, success 1 (25%), failed part-way 1 (25%), achieved nothing 2 (50%)" in out
    if importlib.util.find_spec("matplotlib") is not None:  # the plot extra
        png = tmp_path / "figs" / "progress.png"
        subprocess.run(
            [sys.executable, str(ROOT / "tools" / "goal_progress.py"), str(path), "--plot", str(png)],
            check=True,
            capture_output=True,
        )
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert [p.name for p in png.parent.iterdir()] == ["progress.png"]  # no temporary file left beside it
    # records made before goal_final was written are refused by name, not counted as failures
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"per_episode": [ep("a", "fixed:1", True, 300)]}))
    bad = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "goal_progress.py"), str(old)], capture_output=True, text=True
    )
    assert bad.returncode != 0 and "1 episodes record no goal_final" in bad.stderr
    # a missing file and one that is not JSON: one line naming the file, no traceback
    for bad_path, text in ((tmp_path / "none.json", None), (tmp_path / "torn.json", '{"per_episode": [')):
        if text is not None:
            bad_path.write_text(text)
        cmd = [sys.executable, str(ROOT / "tools" / "goal_progress.py"), str(bad_path)]
        bad = subprocess.run(cmd, capture_output=True, text=True)
        assert bad.returncode != 0 and "Traceback" not in bad.stderr
        assert bad.stderr.strip().count("\n") == 0 and str(bad_path) in bad.stderr
