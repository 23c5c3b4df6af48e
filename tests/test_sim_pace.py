"""Pacing model: validation, determinism and the calibration statistics against robosuite's real teleop demos."""

from __future__ import annotations

import numpy as np
import pytest

from tempovla.expert.pace import HUMAN_PACE, TELEOP_PAUSES, PaceConfig, idle_mask, pause_lengths


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="peak range"):
        PaceConfig(peak=(0.9, 0.5))
    with pytest.raises(ValueError, match="pause_prob"):
        PaceConfig(pause_prob=1.5)
    with pytest.raises(ValueError, match="accel_steps"):
        PaceConfig(accel_steps=(0, 3))
    with pytest.raises(ValueError, match="axis_cap must be in"):
        PaceConfig(axis_cap=1.5)
    with pytest.raises(ValueError, match=r"grasp_dwell range .* \(9, 3\)"):
        PaceConfig(grasp_dwell=(9, 3))
    with pytest.raises(ValueError, match="unknown dwell kind 'lift'"):
        HUMAN_PACE.sample(np.random.default_rng(0)).dwell("lift")


def test_episode_pace_is_a_function_of_the_seed() -> None:
    def draw(seed: int) -> list[float]:
        p = HUMAN_PACE.sample(np.random.default_rng(seed))
        out = [p.peak, float(p.accel_steps)]
        for k in range(30):
            out.append(p.speed(k, 0.2))
            out += p.trans_noise(0.5).tolist() + p.rot_noise(0.5).tolist()
            out += [p.pause_length(), p.overshoot(), float(p.hesitant())]
        return out

    assert draw(3) == draw(3)
    assert draw(3) != draw(4)


def test_speed_profile_ramps_up_and_brakes() -> None:
    p = PaceConfig(wobble_sigma=0.0).sample(np.random.default_rng(0))
    far = [p.speed(k, 0.5) for k in range(30)]
    assert far[0] < far[-1] == pytest.approx(p.peak)
    assert np.all(np.diff(far) >= -1e-12)
    near = [p.speed(50, d) for d in (0.2, 0.02, 0.005, 0.0)]
    assert near == sorted(near, reverse=True) and near[-1] == 0.0


def test_rotation_dead_band_and_cap() -> None:
    p = HUMAN_PACE.sample(np.random.default_rng(0))
    assert np.all(p.rotation(np.array([0.0, 0.0, 0.5 * HUMAN_PACE.rot_deadband])) == 0.0)
    big = p.rotation(np.array([0.0, 0.0, 3.0]))
    assert np.linalg.norm(big) == pytest.approx(HUMAN_PACE.rot_max)


def test_axis_cap_keeps_direction_and_two_merged_steps_inside_the_controller_range() -> None:
    p = PaceConfig(axis_cap=0.5).sample(np.random.default_rng(0))
    v = np.array([0.9, -0.3, 0.45])
    c = p.cap(v)
    assert np.abs(c).max() == pytest.approx(0.5)
    assert np.allclose(c / np.linalg.norm(c), v / np.linalg.norm(v))  # scaled as a whole, not clipped per axis
    small = np.array([0.2, -0.5, 0.1])
    assert np.array_equal(p.cap(small), small)
    # the reason for 0.5: a 2x re-timing merges two steps, and their sum stays inside [-1, 1]
    assert np.abs(p.cap(v) + p.cap(-0.3 * v + 0.8)).max() <= 1.0


def test_dwell_draws_from_its_range() -> None:
    p = PaceConfig(grasp_dwell=(10, 12), release_dwell=(3, 3)).sample(np.random.default_rng(1))
    grasp = {p.dwell("grasp") for _ in range(200)}
    assert grasp == {10, 11, 12}
    assert {p.dwell("release") for _ in range(20)} == {3}


def test_idle_and_pause_detection() -> None:
    a = np.zeros((20, 7))
    a[:5, 0] = 0.5
    a[9:, 0] = 0.5
    assert idle_mask(a).sum() == 4
    assert pause_lengths(a) == [4]
    assert min(TELEOP_PAUSES) >= 3 and max(TELEOP_PAUSES) <= 25


def test_teleop_statistics_match_the_bundled_demos() -> None:
    pytest.importorskip("robosuite")
    pytest.importorskip("h5py")
    from tempovla.expert.pace import pace_stats, teleop_actions

    hand = teleop_actions("handover")
    assert len(hand) == 14 and all(a.shape[1] == 7 for a in hand)
    s = pace_stats(hand)
    # the numbers quoted in docs/testbed.md
    assert s["speed_cv"] == pytest.approx(0.699, abs=0.01)
    assert s["std_y"] == pytest.approx(0.308, abs=0.01)
    demos = hand + teleop_actions("lift") + teleop_actions("wipe")
    lengths = [x for a in demos for x in pause_lengths(a) if x <= 25]
    assert sorted(lengths) == sorted(TELEOP_PAUSES)
