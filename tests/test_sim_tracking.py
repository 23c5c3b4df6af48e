"""Position-target OSC presets: their step response and ramp tracking in the real LIBERO simulator."""

import numpy as np
import pytest

from tempovla.retime.rotations import matrix_to_quat, quat_to_matrix, quat_to_rotvec, rotvec_to_quat
from tempovla.sim.controller import (
    CONTROLLER_PRESETS,
    MAX_LEAD,
    MAX_TARGET_DISTANCE,
    TRACKING_PRESETS,
    ControllerPreset,
    lead_along,
    lead_target,
    target_gap,
    target_rotvec,
    tracking_preset,
)

TRACKING = ("track", "track2", "track3")


def test_one_tracking_preset_per_speed_family():
    assert [TRACKING_PRESETS[f] for f in (1.0, 2.0, 3.0)] == list(TRACKING)
    presets = [CONTROLLER_PRESETS[n] for n in TRACKING]
    assert all(p.absolute and p.substeps == 1 and not p.speed_matched for p in presets)
    assert [p.kp for p in presets] == sorted(p.kp for p in presets) and presets[0].kp > CONTROLLER_PRESETS["default"].kp
    families = (*TRACKING, "track_matched", "track_ff", "track_ahead")
    assert not any(p.absolute for n, p in CONTROLLER_PRESETS.items() if n not in families)
    assert [tracking_preset(s).name for s in (0.5, 1.0, 1.25, 2.0, 2.5, 3.0, 4.0)] == [
        "track",
        "track",
        "track2",
        "track2",
        "track3",
        "track3",
        "track3",
    ]


def test_track_matched_takes_each_speed_familys_gains():
    matched = CONTROLLER_PRESETS["track_matched"]
    for speed in (0.5, 1.0, 1.5, 2.0, 3.0, 4.0):
        family = tracking_preset(speed)
        n, kp, kd = matched.at_speed(speed)
        assert (n, kp) == (1, family.kp) and kd == pytest.approx(2 * np.sqrt(family.kp) * family.damping_ratio)
    with pytest.raises(ValueError, match="speed_family needs absolute targets"):
        ControllerPreset("bad", speed_family=True)
    ff = CONTROLLER_PRESETS["track_ff"]
    assert ff.feedforward and all(ff.at_speed(s) == matched.at_speed(s) for s in (0.5, 1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="feedforward needs absolute targets"):
        ControllerPreset("bad", feedforward=True)
    ahead = CONTROLLER_PRESETS["track_ahead"]
    assert ahead.lookahead and ahead.feedforward and not ff.lookahead
    assert all(ahead.at_speed(s) == matched.at_speed(s) for s in (0.5, 1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="lookahead needs feedforward"):
        ControllerPreset("bad", absolute=True, lookahead=True)


def test_lead_target_moves_a_target_on_along_its_own_motion():
    last = np.r_[0.10, 0.20, 0.30, 0.0, 0.0, 0.1, -1.0]
    now = np.r_[0.104, 0.197, 0.30, 0.0, 0.0, 0.15, 1.0]
    led = lead_target(now, last, 1.5)
    assert np.allclose(led[:3], now[:3] + 1.5 * (now[:3] - last[:3]), atol=1e-12)
    assert np.allclose(led[3:6], [0.0, 0.0, 0.15 + 1.5 * 0.05], atol=1e-9)  # about z: angles add
    assert led[6] == 1.0 and np.array_equal(lead_target(now, None, 1.5), now)  # the gripper kept; no lead at start
    jump = lead_target(np.r_[0.2, 0.2, 0.3, 0.0, 0.0, 1.0, 1.0], last, 1.5)  # a re-planned chunk 10 cm away
    assert np.linalg.norm(jump[:3] - [0.2, 0.2, 0.3]) == pytest.approx(MAX_LEAD[0], rel=1e-9)
    assert jump[5] == pytest.approx(1.0 + MAX_LEAD[1], rel=1e-9)


def test_lead_along_leads_by_the_motion_between_two_other_poses():
    now = np.r_[0.10, 0.20, 0.30, 0.0, 0.0, 0.1, -1.0]
    nxt = np.r_[0.106, 0.20, 0.298, 0.0, 0.0, 0.14, -1.0]
    led = lead_along(now, now, nxt, 1.5)  # ahead: the step the chunk names next
    assert np.allclose(led[:3], now[:3] + 1.5 * (nxt[:3] - now[:3]), atol=1e-12)
    assert np.allclose(led[3:6], [0.0, 0.0, 0.1 + 1.5 * 0.04], atol=1e-9) and led[6] == -1.0
    assert np.array_equal(lead_along(now, now, now, 1.5), now)  # a chunk that stops here: no lead
    last = np.r_[0.09, 0.21, 0.31, 0.1, -0.2, 0.3, 1.0]
    assert np.allclose(lead_target(now, last, 0.9), lead_along(now, last, now, 0.9), atol=1e-12)


def test_a_quaternion_target_is_the_same_pose_as_its_axis_angle():
    rv = np.array([2.2, 2.2, 0.1])  # near pi: a hand pointing down
    q = rotvec_to_quat(rv)
    for quat in (q, -q, 3.0 * q):  # either sign, any scale: one rotation
        assert np.allclose(target_rotvec(np.r_[0.1, 0.2, 0.3, quat, 1.0]), rv, atol=1e-9)
    assert target_gap(np.r_[0.1, 0.2, 0.3, -q, 1.0], np.array([0.1, 0.2, 0.3]), quat_to_matrix(q))[1] < 1e-7
    with pytest.raises(ValueError, match=r"7 wide .* or 8 .* got 6"):
        target_rotvec(np.zeros(6))
    with pytest.raises(ValueError, match="must not be zero"):
        target_rotvec(np.zeros(8))


def test_target_gap_is_the_distance_left_to_the_target():
    rot = np.eye(3)
    action = np.r_[0.1, 0.2, 0.3, 0.0, 0.0, 0.0, -1.0]
    assert target_gap(action, np.array([0.1, 0.2, 0.3]), rot) == (0.0, 0.0)
    pos, ang = target_gap(np.r_[0.1, 0.2, 0.3, 0.0, 0.0, 0.2, 1.0], np.array([0.1, 0.2, 0.25]), rot)
    assert pos == pytest.approx(0.05, rel=1e-12) and ang == pytest.approx(0.2, rel=1e-9)


def target(pos, rot):
    """The absolute action that holds pose (pos, rot) with the fingers open."""
    return np.concatenate([pos, quat_to_rotvec(matrix_to_quat(rot)), [-1.0]])


@pytest.fixture(scope="module")
def tracked(libero_object_env):
    from tempovla.sim.controller import ControlledEnv

    env, init = libero_object_env
    return {name: ControlledEnv(env, name) for name in TRACKING}, init


def step_response(ce, init, axis, steps=20):
    """A constant target 5 cm along ``axis`` from the settled start pose: (the first step from which the hand stays
    within 5% of the step, the peak progress as a fraction of the step, the largest orientation error in rad)."""
    ce.reset(init, settle_steps=10)
    p0, r0 = ce.eef_pose()
    goal = target(p0 + 0.05 * axis, r0)
    progress, tilt = [], []
    for _ in range(steps):
        ce.step(goal)
        p, r = ce.eef_pose()
        progress.append(float((p - p0) @ axis) / 0.05)
        tilt.append(target_gap(goal, p, r)[1])
    progress = np.array(progress)
    outside = np.flatnonzero(np.abs(progress - 1.0) > 0.05)
    return (int(outside[-1]) + 2 if len(outside) else 1), float(progress.max()), max(tilt)


AXES = (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, -1.0]))


@pytest.mark.sim
@pytest.mark.parametrize("name", TRACKING)
def test_a_5cm_step_is_reached_within_5_steps_at_under_5_percent_overshoot(tracked, name):
    envs, init = tracked
    ce = envs[name]
    for axis in AXES:
        settled, peak, tilt = step_response(ce, init, axis)
        assert settled <= 5 and peak < 1.05, (name, axis, settled, peak)
        assert tilt < 0.03  # the orientation held through the move (rad)
    assert ce.action_mode == "absolute" and ce.action_limit() == float("inf")
    assert ce.control_gap["n"] == 20 and ce.control_gap["pos"] / 20 < 0.01  # the distance left, step by step


@pytest.mark.sim
def test_robosuites_default_gains_do_not_track_so(libero_object_env):
    from tempovla.sim.controller import ControlledEnv, ControllerPreset

    env, init = libero_object_env
    settled, peak, _ = step_response(ControlledEnv(env, ControllerPreset("untuned", absolute=True)), init, AXES[0])
    assert settled > 10 and peak > 1.05  # kp 150, critically damped: x overshoots and rings for 19 steps


@pytest.mark.sim
@pytest.mark.parametrize(("name", "speed"), [("track", 1), ("track2", 2), ("track3", 3)])
def test_a_target_moving_at_the_familys_pace_is_followed_about_one_1x_step_behind(tracked, name, speed):
    envs, init = tracked
    ce = envs[name]
    ce.reset(init, settle_steps=10)
    p0, r0 = ce.eef_pose()
    v = 0.006 * speed  # the demonstrations' transit pace (6 mm per step at 1x), at the family's speed
    lags = []
    for t in range(int(0.15 / v)):
        goal = p0 + np.array([v * (t + 1), 0.0, 0.0])
        ce.step(target(goal, r0))
        lags.append(float(goal[0] - ce.eef_pose()[0][0]))
    lag_1x_steps = np.mean(lags[-4:]) / 0.006  # along the path, in 1x steps
    assert 0 < lag_1x_steps < 1.25, (name, lag_1x_steps)


@pytest.mark.sim
def test_feedforward_follows_a_moving_target_on_the_path(libero_object_env):
    from tempovla.sim.controller import ControlledEnv

    env, init = libero_object_env
    lag = {}
    for name in ("track_matched", "track_ff"):
        ce = ControlledEnv(env, name)
        ce.reset(init, settle_steps=10)
        p0, r0 = ce.eef_pose()
        lags = []
        for t in range(25):  # 6 mm per step, the 1x transit pace
            goal = p0 + np.array([0.006 * (t + 1), 0.0, 0.0])
            ce.step(target(goal, r0))
            lags.append(float(goal[0] - ce.eef_pose()[0][0]))
        lag[name] = np.mean(lags[-5:]) / 0.006  # in steps of the path
    assert lag["track_ff"] < 0.35 < 0.8 < lag["track_matched"], lag


@pytest.mark.sim
def test_lookahead_stops_on_the_target_where_the_chunk_stops(libero_object_env):
    """A chunk that moves 8 steps at 2x the transit pace and then holds: the look-ahead lead ends where the chunk
    stops, so the hand overshoots the stop less than under the lead of the last step; without a plan it is track_ff."""
    from tempovla.sim.controller import ControlledEnv

    env, init = libero_object_env
    overshoot, lag = {}, {}
    for name, planned in (("track_ff", False), ("track_ahead", True), ("track_ahead", False)):
        ce = ControlledEnv(env, name)
        ce.reset(init, settle_steps=10)
        p0, r0 = ce.eef_pose()
        path = [p0 + np.array([0.012 * min(t + 1, 8), 0.0, 0.0]) for t in range(16)]
        chunk = np.array([target(p, r0) for p in path])
        if planned:
            ce.plan_targets(chunk)
        reached = []
        for a in chunk:
            ce.step(a)
            reached.append(float(ce.eef_pose()[0][0] - p0[0]))
        overshoot[name, planned] = max(reached) - 0.096
        lag[name, planned] = 0.012 * 6 - reached[5]  # off the ramp before the stop
    assert overshoot["track_ahead", False] == pytest.approx(overshoot["track_ff", False], abs=1e-9)
    assert overshoot["track_ahead", True] < overshoot["track_ff", False] - 0.001, overshoot
    # on the ramp both leads are the motion of one step: the hand is where track_ff puts it
    assert abs(lag["track_ahead", True] - lag["track_ff", False]) < 0.002, lag


@pytest.mark.sim
def test_a_delta_action_sent_to_a_tracking_preset_is_refused(tracked):
    envs, init = tracked
    ce = envs["track"]
    ce.reset(init, settle_steps=10)
    with pytest.raises(ValueError, match=f"absolute end-effector targets.*more than {MAX_TARGET_DISTANCE} m"):
        ce.step(np.array([0.0, 0.0, -0.3, 0.0, 0.0, 0.0, -1.0]))  # a delta action: 'go down 1.5 cm'


@pytest.mark.sim
def test_a_rollout_of_absolute_targets_under_a_tracking_preset(tracked):
    from tempovla.control.rollout import RolloutConfig, rollout
    from tempovla.control.schedulers import FixedScheduler

    envs, init = tracked
    env = envs["track2"]

    class Descend:
        """Targets 2 cm x speed below the hand at each chunk, the orientation held (of the controller's frame: the
        observation's quaternion is the hand body's, a quarter turn about z from it)."""

        def __call__(self, obs, instruction, speed):
            pos, rot = env.eef_pose()
            return np.tile(target(pos + np.array([0.0, 0.0, -0.02 * speed]), rot), (10, 1))

    out = rollout(env, Descend(), init, scheduler=FixedScheduler(2.0), config=RolloutConfig(5, 10))
    assert out["error"] is None and out["steps"] == 10 and out["clipped_fraction"] == 0.0
    z = np.array(out["path"])[:, 2]
    assert z[-1] == pytest.approx(z[0] - 0.08, abs=0.01)  # two chunks of 4 cm each, reached
    assert 0 < out["controller_gap_pos"] < 0.03 and out["controller_gap_rot"] < 0.02
