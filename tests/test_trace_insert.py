"""benchmarks/trace_insert.py: the attempt list it reads and the tilt it reports."""

import math

import numpy as np
import pytest

from scripts import load_script


@pytest.fixture(scope="module")
def ti():
    return load_script("benchmarks/trace_insert.py")


def test_attempt_lists_ranges_and_singles(ti):
    assert ti.parse_attempts("0-3") == [0, 1, 2, 3]
    assert ti.parse_attempts("5,0-1,5") == [0, 1, 5]


@pytest.mark.parametrize("bad", ["", "3-1", "a", "-2", "1,,x"])
def test_a_bad_attempt_list_is_one_line_naming_it(ti, bad):
    with pytest.raises(SystemExit, match="not an attempt list"):
        ti.parse_attempts(bad)


def test_tilt_of_upright_tipped_and_upside_down_bodies(ti):
    assert ti.tilt_deg(np.array([1.0, 0.0, 0.0, 0.0])) == 0.0
    # a turn about the vertical alone keeps the body upright
    half = math.radians(70) / 2
    assert ti.tilt_deg(np.array([math.cos(half), 0.0, 0.0, math.sin(half)])) == pytest.approx(0.0, abs=1e-9)
    # 50 degrees about x, then any turn about z: 50 degrees from the vertical
    a, b = math.radians(50) / 2, math.radians(30) / 2
    qx = np.array([math.cos(a), math.sin(a), 0.0, 0.0])
    qz = np.array([math.cos(b), 0.0, 0.0, math.sin(b)])
    w1, x1, y1, z1 = qz
    w2, x2, y2, z2 = qx
    q = np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )
    assert ti.tilt_deg(q) == pytest.approx(50.0)
    assert ti.tilt_deg(np.array([0.0, 1.0, 0.0, 0.0])) == pytest.approx(180.0)
