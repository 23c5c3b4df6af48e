"""``tempovla study table1`` (tempovla.eval.table1): replay results pooled over suites, against the paper's Table 1."""

import importlib.util
import json
import subprocess
import sys

import pytest

from tempovla.eval import table1 as t1


def result(suite, counts, n=10, speeds=(0.5, 1.0, 2.0), mode="exact", seed=0):
    return {
        "mode": mode,
        "seed": seed,
        "dataset": f"runs/{suite}",
        "speeds": [{"speed": s, "successes": k, "episodes": n} for s, k in zip(speeds, counts, strict=True)],
        "per_episode": [{"file": f"{suite}_task0_x_demo.hdf5", "speed": 1.0, "success": True}],
    }


def test_pooled_row_sums_successes_and_episodes():
    a, b = result("libero_goal", [8, 10, 5]), result("libero_10", [2, 30, 1], n=30)
    table = t1.pool([(t1.suite_of(a), a), (t1.suite_of(b), b)])
    assert [r["name"] for r in table["rows"]] == ["libero_goal", "libero_10"]
    pooled = table["pooled"]["cells"]
    assert [(c["successes"], c["episodes"]) for c in pooled] == [(10, 40), (40, 40), (6, 40)]
    assert pooled[0]["rate"] == 0.25
    lo, hi = pooled[1]["ci"]
    assert lo < 1.0 and hi == 1.0  # Wilson: 40 of 40 is not a certainty
    assert table["paper"] == [83.0, 97.6, 67.5]
    text = t1.format_table(table)
    assert "| pooled minus paper (points) | -58.0 | +2.4 | -52.5 |" in text
    assert "| libero_10 (30 demos) | 6.7 [" in text


def test_mixed_speeds_or_settings_are_refused_by_name():
    a = result("libero_goal", [8, 10, 5])
    with pytest.raises(ValueError, match=r"libero_10: speeds \[0.5, 1.0\] differ"):
        t1.pool([("libero_goal", a), ("libero_10", result("libero_10", [1, 2], speeds=(0.5, 1.0)))])
    with pytest.raises(ValueError, match="libero_10: seed 1 differs"):
        t1.pool([("libero_goal", a), ("libero_10", result("libero_10", [1, 2, 3], seed=1))])
    with pytest.raises(ValueError, match="at least one"):
        t1.pool([])


def test_a_speed_the_paper_lacks_gets_a_dash():
    a = result("libero_object", [9, 10], speeds=(1.0, 3.0))
    text = t1.format_table(t1.pool([("libero_object", a)]))
    assert text.splitlines()[2] == "| paper, Table 1 | 97.6 | - |"
    assert text.splitlines()[-1] == "| pooled minus paper (points) | -7.6 | - |"


def test_per_task_counts_each_files_successes_per_speed():
    r = result("libero_10", [1, 2, 0], n=2)
    r["per_episode"] = [
        {"file": "libero_10_task1_b_demo.hdf5", "speed": 0.5, "success": True},
        {"file": "libero_10_task1_b_demo.hdf5", "speed": 1.0, "success": True},
        {"file": "libero_10_task0_a_demo.hdf5", "speed": 1.0, "success": True},
        {"file": "libero_10_task0_a_demo.hdf5", "speed": 0.5, "success": False},
        {"file": "libero_10_task0_a_demo.hdf5", "speed": 2.0, "success": False},
    ]
    lines = t1.per_task(r).splitlines()
    assert lines[0] == "| task file | 0.5x | 1x | 2x |"
    assert lines[2] == "| libero_10_task0_a_demo.hdf5 | 0/1 | 1/1 | 0/1 |"
    assert lines[3] == "| libero_10_task1_b_demo.hdf5 | 1/1 | 1/1 | - |"


def test_per_task_without_per_episode_rows_is_refused():
    r = result("libero_10", [1, 2, 0])
    r["per_episode"] = []
    with pytest.raises(ValueError, match="--per-episode"):
        t1.per_task(r)


def test_the_command_prints_writes_and_plots_a_row_at_0_and_100_percent(tmp_path):
    # 0 of 3 and 3 of 3 per suite (pooled 0 of 6, 6 of 6): Wilson bounds a hair past the point, the plot still drawn
    files = []
    for suite in ("libero_goal", "libero_10"):
        path = tmp_path / f"{suite}.json"
        path.write_text(json.dumps(result(suite, [0, 3], n=3, speeds=(0.5, 1.0))))
        files.append(str(path))
    cmd = [sys.executable, "-m", "tempovla.cli", "study", "table1", *files, "--json", str(tmp_path / "t.json")]
    if importlib.util.find_spec("matplotlib") is not None:  # the plot extra
        cmd += ["--plot", str(tmp_path / "figs" / "table1.png")]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    assert "| pooled, 2 suites (6 demos) | 0.0 [0, 39] | 100.0 [61, 100] |" in out
    assert json.loads((tmp_path / "t.json").read_text())["pooled"]["cells"][1]["successes"] == 6
    if "--plot" in cmd:
        assert (tmp_path / "figs" / "table1.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a file that is not a replay result: one line naming it, exit status 2
    (tmp_path / "bad.json").write_text(json.dumps({"results": []}))
    bad = subprocess.run([*cmd[:5], str(tmp_path / "bad.json")], capture_output=True, text=True)
    assert bad.returncode == 2 and "bad.json: no 'speeds' list in it" in bad.stderr and "Traceback" not in bad.stderr
