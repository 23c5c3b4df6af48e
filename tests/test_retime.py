from fractions import Fraction

import numpy as np
import pytest

from tempovla.retime import ActionLayout, motion_error, retime, retime_batch, segment, speed_fraction
from tempovla.retime.rotations import from_rotvec, to_rotvec
from trajectories import piecewise_trajectory

LIBERO = ActionLayout.preset("libero")


def constant_segment(n=40, v=(0.3, -0.2, 0.1, 0.0, 0.05, 0.0)):
    return np.concatenate([np.tile(v, (n, 1)), -np.ones((n, 1))], axis=1)


@pytest.mark.parametrize("mode", ["exact", "paper"])
@pytest.mark.parametrize("seed", range(4))
def test_constant_velocity_segment_at_2x_halves_exactly(mode, seed):
    a = constant_segment(40)
    r = retime(a, 2.0, LIBERO, rng=seed, mode=mode)
    # Paper mode passes an odd leading offset and the odd frame left at the end through at 1x.
    assert len(r.actions) == 20 if mode == "exact" else len(r.actions) in (20, 21)
    np.testing.assert_allclose(r.actions[:, :6].sum(0), a[:, :6].sum(0), rtol=1e-14)
    # Each step covers a whole number of source frames, 2 inside; with an odd chunk-start offset exact mode puts
    # 3 frames in the first step and 1 in the last (the step at a boundary covers s/2 to 3s/2 frames).
    frames_per_step = r.actions[:, 0] / a[0, 0]
    np.testing.assert_allclose(frames_per_step, np.rint(frames_per_step), atol=1e-12)
    np.testing.assert_allclose(frames_per_step[1:-1], 2.0, atol=1e-12)
    assert set(np.rint(frames_per_step[[0, -1]])) <= ({1.0, 2.0} if mode == "paper" else {1.0, 2.0, 3.0})
    assert r.valid.all()
    np.testing.assert_array_equal(r.source, np.rint(np.concatenate([[0], np.cumsum(frames_per_step)[:-1]])))


@pytest.mark.parametrize("mode", ["exact", "paper"])
def test_constant_velocity_segment_at_half_speed_doubles_exactly(mode):
    a = constant_segment(30)
    r = retime(a, 0.5, LIBERO, rng=0, mode=mode)
    assert len(r.actions) == 60
    np.testing.assert_allclose(r.actions[:, :6], 0.5 * a[:1, :6].repeat(60, 0), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(r.valid, np.tile([True, False], 30))


@pytest.mark.parametrize("mode", ["exact", "paper"])
def test_speed_one_is_the_identity(mode):
    a = piecewise_trajectory(np.random.default_rng(3))
    r = retime(a, 1.0, LIBERO, rng=0, mode=mode)
    np.testing.assert_array_equal(r.actions, a)
    assert r.valid.all()
    np.testing.assert_array_equal(r.source, np.arange(len(a)))


def test_paper_mode_passthrough_frames_are_verbatim_and_chunks_split_equally():
    a = piecewise_trajectory(np.random.default_rng(1), n_pieces=1, piece_len=(23, 24))
    bounds = np.array([0, len(a)])
    r = retime(a, 1.5, LIBERO, rng=np.random.default_rng(5), mode="paper", boundaries=bounds)
    # q = 3, p = 2: offset r frames verbatim, then (23 - r) // 3 chunks of 2 equal steps, then the rest verbatim.
    offset = int(np.flatnonzero(~r.valid)[0]) - 1
    n_chunks = (23 - offset) // 3
    np.testing.assert_array_equal(r.actions[:offset], a[:offset])
    for c in range(n_chunks):
        src = a[offset + 3 * c : offset + 3 * c + 3, :6].sum(0)
        out = r.actions[offset + 2 * c : offset + 2 * c + 2, :6]
        np.testing.assert_allclose(out, np.tile(src / 2, (2, 1)), atol=1e-14)
    tail = 23 - offset - 3 * n_chunks
    if tail:
        np.testing.assert_array_equal(r.actions[-tail:], a[-tail:])


def test_paper_mode_falls_short_of_the_speed_and_exact_mode_hits_it(handover_actions):
    layout = ActionLayout.preset("bimanual_eef")
    for s in (1.25, 1.5, 2.0):
        n = sum(len(a) for a in handover_actions)
        rng = np.random.default_rng(0)
        paper = sum(len(retime(a, s, layout, rng=rng, mode="paper").actions) for a in handover_actions)
        exact = sum(len(retime(a, s, layout, rng=rng, mode="exact").actions) for a in handover_actions)
        assert n / paper < s - 0.03
        assert abs(n / exact / s - 1) < 0.01


@pytest.mark.parametrize("speed", [0.25, 0.5, 0.75, 1.25, 1.5, 2.0, 3.0, 4.0])
def test_exact_mode_keeps_data_ratio_within_one_percent_on_real_teleop(handover_actions, speed):
    layout = ActionLayout.preset("bimanual_eef")
    rng = np.random.default_rng(0)
    out = [retime(a, speed, layout, rng=rng) for a in handover_actions]
    ratio = sum(map(len, handover_actions)) / sum(len(r.actions) for r in out)
    assert abs(ratio / speed - 1) < 0.01
    assert max(motion_error(a, r, layout) for a, r in zip(handover_actions, out, strict=True)) < 1e-9


def test_quaternion_rotation_round_trip_matches_axis_angle():
    rng = np.random.default_rng(2)
    a = piecewise_trajectory(rng)
    quat_layout = ActionLayout.preset("eef_delta_quat")
    aq = np.concatenate([a[:, :3], from_rotvec(a[:, 3:6], "quat_xyzw"), a[:, 6:]], axis=1)
    bounds = segment(a, LIBERO)
    for s in (0.75, 1.5, 2.5):
        r_aa = retime(a, s, LIBERO, rng=np.random.default_rng(9), boundaries=bounds)
        r_q = retime(aq, s, quat_layout, rng=np.random.default_rng(9), boundaries=bounds)
        np.testing.assert_allclose(to_rotvec(r_q.actions[:, 3:7], "quat_xyzw"), r_aa.actions[:, 3:6], atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(r_q.actions[:, 3:7], axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("speed", [0.5, 2.0])
def test_absolute_targets_keep_the_path(speed):
    layout = ActionLayout.preset("eef_absolute_quat")
    n = 40
    # A path along a line with a constant-rate rotation about z; gripper closes halfway.
    pos = np.stack([np.linspace(0, 1, n), np.zeros(n), np.zeros(n)], 1)
    quat = from_rotvec(np.stack([np.zeros(n), np.zeros(n), np.linspace(0, 1, n)], 1), "quat_xyzw")
    grip = np.where(np.arange(n) < 20, -1.0, 1.0)[:, None]
    a = np.concatenate([pos, quat, grip], 1)
    r = retime(a, speed, layout, rng=0)
    assert abs(len(r.actions) - n / speed) <= 1
    # Every output target lies on the path (on the line, rotation about z only), in order, ending where it ended.
    np.testing.assert_allclose(r.actions[:, 1:3], 0, atol=1e-15)
    assert np.all(np.diff(r.actions[:, 0]) >= -1e-15)
    np.testing.assert_allclose(r.actions[-1], a[-1], atol=1e-12)
    rv = to_rotvec(r.actions[:, 3:7], "quat_xyzw")
    np.testing.assert_allclose(rv[:, :2], 0, atol=1e-12)
    np.testing.assert_allclose(rv[:, 2], r.actions[:, 0], atol=1e-12)  # x and yaw advance together on this path
    if speed == 2.0:
        # Every step ends on a source frame, so each target is the source target of that frame, exactly.
        ends = np.rint(r.time[1:]).astype(int)
        np.testing.assert_array_equal(r.time[1:], ends)
        assert np.median(np.diff(ends)) == 2
        np.testing.assert_array_equal(r.actions, a[ends - 1])


def test_gripper_values_are_copied_never_averaged():
    a = piecewise_trajectory(np.random.default_rng(4), n_pieces=8)
    a[:, 6] = np.where(a[:, 6] > 0, 0.9, -0.7)
    for s in (0.3, 0.75, 1.7, 3.3):
        for mode in ("exact", "paper"):
            r = retime(a, s, LIBERO, rng=1, mode=mode)
            assert set(np.unique(r.actions[:, 6])) <= {0.9, -0.7}


def test_same_seed_same_result_and_fresh_offsets_differ():
    a = piecewise_trajectory(np.random.default_rng(0))
    r1 = retime(a, 1.25, LIBERO, rng=np.random.default_rng(7))
    r2 = retime(a, 1.25, LIBERO, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(r1.actions, r2.actions)
    rng = np.random.default_rng(0)
    starts = {tuple(retime(a, 1.25, LIBERO, rng=rng).source[:12]) for _ in range(20)}
    assert len(starts) > 1


def test_online_offsets_eventually_cover_every_source_frame():
    a = piecewise_trajectory(np.random.default_rng(0))
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(60):
        r = retime(a, 1.5, LIBERO, rng=rng)
        seen.update(r.source[r.valid].tolist())
    assert seen == set(range(len(a)))


def test_speed_fraction_reports_what_is_used():
    assert speed_fraction(0.75) == Fraction(3, 4)
    assert speed_fraction(1.3) == Fraction(13, 10)
    assert speed_fraction(1 / 3) == Fraction(1, 3)
    r = retime(constant_segment(), 1.3333333, LIBERO, rng=0)
    assert r.speed == Fraction(4, 3) and r.requested_speed == pytest.approx(1.3333333)


@pytest.mark.parametrize(
    ("actions", "speed", "match"),
    [
        (np.full((5, 7), np.nan), 1.5, "non-finite value nan at step 0, column 0"),
        (np.zeros((5, 6)), 1.5, "width 6, layout 'libero' expects 7"),
        (np.zeros((0, 7)), 1.5, "empty episode"),
        (np.zeros((5, 7)), 0.0, "positive finite number, got 0.0"),
        (np.zeros((5, 7)), -1.0, "positive finite number, got -1.0"),
        (np.zeros((5, 7)), float("nan"), "positive finite number, got nan"),
        (np.zeros((5, 7)), float("inf"), "positive finite number, got inf"),
        (np.zeros(7), 1.5, "2-D"),
    ],
)
def test_bad_input_is_named(actions, speed, match):
    with pytest.raises(ValueError, match=match):
        retime(actions, speed, LIBERO, rng=0)


def test_non_unit_quaternion_is_rejected():
    layout = ActionLayout.preset("eef_delta_quat")
    a = np.zeros((4, 8))
    a[:, 6] = 1.0
    a[2, 6] = 1.5
    with pytest.raises(ValueError, match=r"quaternion at step 2 has norm 1\.5"):
        retime(a, 2.0, layout, rng=0)


def test_unknown_mode_is_rejected():
    with pytest.raises(ValueError, match="unknown re-timing mode 'fast'"):
        retime(constant_segment(), 2.0, LIBERO, rng=0, mode="fast")


@pytest.mark.parametrize("mode", ["exact", "paper"])
@pytest.mark.parametrize("speed", [0.5, 1 / 3, 0.25])
def test_batch_equals_one_by_one_when_no_offset_is_drawn(mode, speed):
    # With q = 1 there is no random offset, so a batch must reproduce each episode re-timed alone, bit for bit.
    rng = np.random.default_rng(11)
    eps = [piecewise_trajectory(rng) for _ in range(5)]
    batch = retime_batch(eps, speed, LIBERO, rng=0, mode=mode)
    assert len(batch) == 5 and batch.offsets[-1] == len(batch.actions)
    for i, a in enumerate(eps):
        one, from_batch = retime(a, speed, LIBERO, rng=0, mode=mode), batch.episode(i)
        np.testing.assert_array_equal(from_batch.actions, one.actions)
        np.testing.assert_array_equal(from_batch.source, one.source)
        np.testing.assert_array_equal(from_batch.time, one.time)
        np.testing.assert_array_equal(from_batch.out_bounds, one.out_bounds)


@pytest.mark.parametrize("mode", ["exact", "paper"])
def test_batch_episodes_keep_their_own_motion_and_ratio(mode):
    rng = np.random.default_rng(12)
    eps = [piecewise_trajectory(rng, n_pieces=6, piece_len=(20, 60)) for _ in range(6)]
    batch = retime_batch(eps, 1.5, LIBERO, rng=3, mode=mode)
    for i, a in enumerate(eps):
        r = batch.episode(i)
        assert motion_error(a, r, LIBERO) < 1e-12
        assert r.time[0] == 0 and r.time[-1] == len(a)
        np.testing.assert_array_equal(r.source[r.valid], r.time[:-1][r.valid])
        if mode == "exact":
            assert abs(len(r.actions) - len(a) / 1.5) <= 1


def test_batch_absolute_paths_restart_at_each_episode():
    layout = ActionLayout.preset("joint_position")
    eps = [np.concatenate([np.linspace(k, k + 1, 20)[:, None].repeat(7, 1), -np.ones((20, 1))], 1) for k in (0, 5)]
    batch = retime_batch(eps, 0.5, layout, rng=0)
    for i, a in enumerate(eps):
        np.testing.assert_array_equal(batch.episode(i).actions, retime(a, 0.5, layout, rng=0).actions)
        assert batch.episode(i).actions[0, 0] == a[0, 0]  # holds its own first target, not the previous episode's
