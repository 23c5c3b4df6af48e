"""tools/compare_demos.py, run as a user would: two generate runs of the same placements, attempt by attempt."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "tools" / "compare_demos.py"


def compare(old: Path, new: Path, *args: str) -> dict:
    """The comparison the tool writes with ``--json``."""
    out = old.parent / "cmp.json"
    subprocess.run([sys.executable, str(SCRIPT), str(old), str(new), *args, "--json", str(out)], check=True)
    return json.loads(out.read_text())


def write_run(folder: Path, task: int, kept: dict[int, np.ndarray]) -> None:
    """One task file as generate writes it: ``data`` with ``task_index``, a demo per kept attempt."""
    folder.mkdir(parents=True, exist_ok=True)
    with h5py.File(folder / f"suite_task{task}_demo.hdf5", "w") as f:
        data = f.create_group("data")
        data.attrs["task_index"] = task
        for i, (attempt, actions) in enumerate(sorted(kept.items())):
            g = data.create_group(f"demo_{i}")
            g.attrs["attempt"] = attempt
            g.create_dataset("actions", data=actions)


def test_kept_attempts_discordant_pairs_and_identical_demos_are_counted_per_task(tmp_path: Path) -> None:
    a = np.zeros((10, 7))
    b = np.ones((12, 7))
    # task 0: old kept 0, 1, 2; new kept 1, 2, 3 (attempt 1 unchanged, attempt 2 changed)
    write_run(tmp_path / "old", 0, {0: a, 1: a, 2: a})
    write_run(tmp_path / "new", 0, {1: a, 2: b, 3: b})
    # task 1: only the new run kept anything; attempt 7 lies beyond --attempts 5 and is left out
    write_run(tmp_path / "old", 1, {})
    write_run(tmp_path / "new", 1, {0: b, 4: b, 7: b})
    result = compare(tmp_path / "old", tmp_path / "new", "--attempts", "5")
    t0, t1 = result["tasks"]
    assert (t0["old"], t0["new"], t0["only_old"], t0["only_new"], t0["identical"], t0["both"]) == (3, 3, [0], [3], 1, 2)
    assert (t0["mean_steps_old"], t0["mean_steps_new"]) == (10.0, 34 / 3)
    assert (t1["old"], t1["new"], t1["only_new"]) == (0, 2, [0, 4])
    total = result["all"]
    assert (total["old"], total["new"], total["only_old"], total["only_new"], total["attempts"]) == (3, 5, 1, 3, 10)
    assert total["mcnemar_p"] == pytest.approx(0.625)  # 1 vs 3 discordant: 2 * (1 + 4) / 16


def test_the_command_prints_the_table_writes_json_and_refuses_a_folder_that_is_not_a_run(tmp_path: Path) -> None:
    write_run(tmp_path / "old", 2, {0: np.zeros((5, 7))})
    write_run(tmp_path / "new", 2, {0: np.zeros((5, 7)), 1: np.zeros((6, 7))})
    out = tmp_path / "cmp.json"
    done = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path / "old"), str(tmp_path / "new"), "--json", str(out)],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "old 1/2" in done.stdout and "new 2/2" in done.stdout and "identical 1/1" in done.stdout
    assert json.loads(out.read_text())["attempts_per_task"] == 2  # attempts 0 and 1 seen: two per task
    bad = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path / "nowhere"), str(tmp_path / "new")], capture_output=True, text=True
    )
    assert bad.returncode != 0 and "not a folder: " in bad.stderr and "nowhere" in bad.stderr
    write_run(tmp_path / "twice", 2, {})
    (tmp_path / "twice" / "suite_task2_demo.hdf5").rename(tmp_path / "twice" / "a.hdf5")
    write_run(tmp_path / "twice", 2, {})
    bad = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path / "twice"), str(tmp_path / "new")], capture_output=True, text=True
    )
    assert bad.returncode != 0 and "two files of task 2" in bad.stderr
