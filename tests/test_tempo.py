import numpy as np
import pytest

from tempovla.retime import ActionLayout, additive_motion
from tempovla.retime.tempo import normalize_tempo, pace_cv

LIBERO = ActionLayout.preset("libero")


def demo(pace: float, n: int = 60) -> np.ndarray:
    """A reach along x then back, at a given per-step pace; 10 still frames between."""
    out = np.zeros((2 * n + 10, 7))
    out[:n, 0] = pace
    out[n + 10 :, 0] = -pace
    out[:, 6] = -1
    return out


def test_two_demonstrators_at_different_paces_end_at_one_pace():
    slow, fast = demo(0.2, 60), demo(0.4, 30)
    res = normalize_tempo([slow, fast], LIBERO)
    target = res.target_pace["translate"]
    for r in res.episodes:
        moving = np.abs(r.actions[:, 0]) > 0.02
        np.testing.assert_allclose(np.abs(r.actions[moving, 0]).mean(), target, rtol=0.05)
    assert res.report["translate"]["cv_before"] > 0.3
    assert res.report["translate"]["cv_after"] < 0.1 * res.report["translate"]["cv_before"] + 0.05


def test_segment_motion_and_still_segments_are_kept():
    slow, fast = demo(0.2, 60), demo(0.4, 30)
    res = normalize_tempo([slow, fast], LIBERO)
    for a, r, speeds in zip([slow, fast], res.episodes, res.segment_speeds, strict=True):
        src = np.add.reduceat(additive_motion(a, LIBERO), r.bounds[:-1], axis=0)
        dst = np.add.reduceat(additive_motion(r.actions, LIBERO), r.out_bounds[:-1], axis=0)
        np.testing.assert_allclose(dst, src, atol=1e-12)
        assert speeds[1] == 1.0  # the pause


def test_real_teleop_spread_shrinks(handover_actions):
    layout = ActionLayout.preset("bimanual_eef")
    res = normalize_tempo(handover_actions, layout)
    assert res.report["all"]["cv_after"] < res.report["all"]["cv_before"]
    assert pace_cv(handover_actions, layout)["all"]["cv"] == pytest.approx(res.report["all"]["cv_before"])


def test_bad_speed_range_is_rejected():
    with pytest.raises(ValueError, match="speed_range"):
        normalize_tempo([demo(0.2)], LIBERO, speed_range=(2.0, 4.0))
