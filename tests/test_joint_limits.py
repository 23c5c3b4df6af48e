"""benchmarks/joint_limits.py: joints near their limits, and the re-timed replays of the demos that reach them."""

import numpy as np
import pytest

from scripts import load_script


@pytest.fixture(scope="module")
def jl():
    return load_script("benchmarks/joint_limits.py")


def test_near_limit_either_end(jl):
    ranges = np.array([[-1.0, 1.0], [-3.07, -0.07], [0.0, 2.0]])
    q = np.array([0.98, -3.05, 1.0])
    np.testing.assert_array_equal(jl.near_limit(q, ranges, 0.03), [True, True, False])
    np.testing.assert_array_equal(jl.near_limit(q, ranges, 0.01), [False, False, False])
    np.testing.assert_array_equal(jl.near_limit(np.array([-1.0, -0.08, 0.005]), ranges, 0.03), [True, True, True])


def test_compare_groups_by_joint_and_skips_1x(jl):
    rows = [
        {"file": "f", "episode": "demo_0", "steps": [0, 0, 0, 23]},
        {"file": "f", "episode": "demo_1", "steps": [0, 0, 0, 0]},
        {"file": "f", "episode": "demo_2", "steps": [5, 0, 0, 7]},
    ]
    per = [
        ("demo_0", 1.0, True),
        ("demo_0", 0.5, False),
        ("demo_0", 2.0, False),
        ("demo_1", 1.0, True),
        ("demo_1", 0.5, True),
        ("demo_1", 2.0, False),
        ("demo_2", 1.0, True),
        ("demo_2", 0.5, True),
        ("demo_2", 2.0, True),
    ]
    replay = {"per_episode": [{"file": "f", "episode": e, "speed": s, "success": ok} for e, s, ok in per]}
    out = jl.compare(rows, replay)
    assert out["clear"] == {"demos": 1, "retimed": 2, "successes": 1}
    assert out["joint4"] == {"demos": 2, "retimed": 4, "successes": 2}
    assert out["joint1"] == {"demos": 1, "retimed": 2, "successes": 2}
    assert "joint2" not in out
