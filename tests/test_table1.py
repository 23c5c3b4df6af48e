"""benchmarks/table1.py: replay results pooled over suites, against the paper's Table 1."""

import pytest

from scripts import load_script


@pytest.fixture(scope="module")
def t1():
    return load_script("benchmarks/table1.py")


def result(suite, counts, n=10, speeds=(0.5, 1.0, 2.0), mode="exact", seed=0):
    return {
        "mode": mode,
        "seed": seed,
        "dataset": f"runs/{suite}",
        "speeds": [{"speed": s, "successes": k, "episodes": n} for s, k in zip(speeds, counts, strict=True)],
        "per_episode": [{"file": f"{suite}_task0_x_demo.hdf5", "speed": 1.0, "success": True}],
    }


def test_pooled_row_sums_successes_and_episodes(t1):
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


def test_mixed_speeds_or_settings_are_refused_by_name(t1):
    a = result("libero_goal", [8, 10, 5])
    with pytest.raises(ValueError, match=r"libero_10: speeds \[0.5, 1.0\] differ"):
        t1.pool([("libero_goal", a), ("libero_10", result("libero_10", [1, 2], speeds=(0.5, 1.0)))])
    with pytest.raises(ValueError, match="libero_10: seed 1 differs"):
        t1.pool([("libero_goal", a), ("libero_10", result("libero_10", [1, 2, 3], seed=1))])
    with pytest.raises(ValueError, match="at least one"):
        t1.pool([])


def test_a_speed_the_paper_lacks_gets_a_dash(t1):
    a = result("libero_object", [9, 10], speeds=(1.0, 3.0))
    text = t1.format_table(t1.pool([("libero_object", a)]))
    assert text.splitlines()[2] == "| paper, Table 1 | 97.6 | - |"
    assert text.splitlines()[-1] == "| pooled minus paper (points) | -7.6 | - |"


def test_per_task_counts_each_files_successes_per_speed(t1):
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


def test_per_task_without_per_episode_rows_is_refused(t1):
    r = result("libero_10", [1, 2, 0])
    r["per_episode"] = []
    with pytest.raises(ValueError, match="--per-episode"):
        t1.per_task(r)
