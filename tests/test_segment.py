import numpy as np
import pytest

from tempovla.retime import ActionLayout, motion_modes, segment

LIBERO = ActionLayout.preset("libero")


def frames(*pieces):
    """Concatenate (n, translation, rotation, gripper) pieces into LIBERO actions."""
    rows = [np.tile(np.concatenate([t, r, [g]]), (n, 1)) for n, t, r, g in pieces]
    return np.concatenate(rows).astype(float)


Z = [0.0, 0.0, 0.0]


def test_four_motion_modes():
    a = frames((4, Z, Z, -1), (4, [0.5, 0, 0], Z, -1), (4, Z, [0, 0, 0.1], -1), (4, [0.5, 0, 0], [0, 0, 0.1], -1))
    np.testing.assert_array_equal(motion_modes(a, LIBERO), [0] * 4 + [1] * 4 + [2] * 4 + [3] * 4)
    np.testing.assert_array_equal(segment(a, LIBERO, min_length=1, smooth=1), [0, 4, 8, 12, 16])


def test_direction_reversal_cuts_at_threshold():
    a = frames((10, [0.5, 0, 0], Z, -1), (10, [-0.5, 0.1, 0], Z, -1))
    np.testing.assert_array_equal(segment(a, LIBERO, smooth=1), [0, 10, 20])
    # A 45 degree turn is not a reversal at 90 degrees, but is at 30.
    b = frames((10, [0.5, 0, 0], Z, -1), (10, [0.5, 0.5, 0], Z, -1))
    np.testing.assert_array_equal(segment(b, LIBERO, smooth=1), [0, 20])
    np.testing.assert_array_equal(segment(b, LIBERO, smooth=1, direction_threshold_deg=30), [0, 10, 20])


def test_gripper_switch_is_a_hard_anchor_that_min_length_never_removes():
    a = frames((10, [0.5, 0, 0], Z, -1), (1, [0.5, 0, 0], Z, 1), (10, [0.5, 0, 0], Z, -1))
    np.testing.assert_array_equal(segment(a, LIBERO, min_length=5), [0, 10, 11, 21])


def test_short_jitter_segment_is_merged():
    a = frames((10, [0.5, 0, 0], Z, -1), (1, Z, Z, -1), (10, [0.5, 0, 0], Z, -1))
    np.testing.assert_array_equal(segment(a, LIBERO, min_length=1, smooth=1), [0, 10, 11, 21])
    assert len(segment(a, LIBERO, min_length=3, smooth=1)) == 3


def test_bimanual_boundaries_are_the_union_of_both_arms():
    layout = ActionLayout.preset("bimanual_eef")
    left = frames((10, [0.5, 0, 0], Z, -1), (10, [-0.5, 0, 0], Z, -1), (10, [-0.5, 0, 0], Z, -1))
    right = frames((10, [0, 0.5, 0], Z, -1), (10, [0, 0.5, 0], Z, -1), (10, [0, -0.5, 0], Z, -1))
    np.testing.assert_array_equal(segment(np.concatenate([left, right], 1), layout, smooth=1), [0, 10, 20, 30])


def test_bad_parameters_are_rejected():
    a = frames((5, [0.5, 0, 0], Z, -1))
    with pytest.raises(ValueError, match="empty"):
        segment(np.zeros((0, 7)), LIBERO)
    with pytest.raises(ValueError, match="direction_threshold_deg"):
        segment(a, LIBERO, direction_threshold_deg=0)


def test_real_teleoperation_segments_are_not_jitter(handover_actions):
    layout = ActionLayout.preset("bimanual_eef")
    lengths = np.concatenate([np.diff(segment(a, layout)) for a in handover_actions])
    raw = np.concatenate([np.diff(segment(a, layout, min_length=1, smooth=1)) for a in handover_actions])
    # The paper's raw rule cuts this noisy data into ~5-frame pieces; the defaults keep segments several times longer.
    assert raw.mean() < 8
    assert lengths.mean() > 2 * raw.mean()
    assert lengths.min() >= 1
