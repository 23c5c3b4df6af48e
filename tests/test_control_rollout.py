"""Chunked rollouts in the real LIBERO simulator."""

import numpy as np
import pytest

from tempovla.control.rollout import RolloutConfig, budget, quat_gap, rollout, step_budget
from tempovla.control.schedulers import FixedScheduler, PiecewiseScheduler
from tempovla.retime.rotations import rotvec_to_quat


def test_step_gap_is_zero_for_a_realised_request_and_measures_the_shortfall():
    q0 = rotvec_to_quat(np.zeros(3))
    q1 = rotvec_to_quat(np.array([0.0, 0.0, 0.05]))
    action = np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.1, -1.0])
    pos, rot = quat_gap(action, np.zeros(3), q0, np.array([0.01, 0.0, 0.0]), q1)
    assert pos == pytest.approx(0.0, abs=1e-12) and rot == pytest.approx(0.0, abs=1e-12)
    pos, rot = quat_gap(action, np.zeros(3), q0, np.zeros(3), q0)
    assert pos == pytest.approx(0.01) and rot == pytest.approx(0.05)
    # requests beyond the controller's input range are clipped first
    pos, _ = quat_gap(np.array([3.0, 0, 0, 0, 0, 0, -1]), np.zeros(3), q0, np.array([0.05, 0, 0]), q0)
    assert pos == pytest.approx(0.0, abs=1e-12)


def test_one_budget_rule_fixed_slow_speeds_get_more_every_dynamic_schedule_the_1x_budget():
    cfg = RolloutConfig(max_steps=100)
    assert budget(cfg, FixedScheduler(0.5)) == 200
    assert budget(cfg, FixedScheduler(0.75)) == 134  # ceil(133.33)
    assert budget(cfg, FixedScheduler(1.5)) == 100
    # a schedule that can go as slow as 0.25x still gets the 1x budget: it is compared with the 1x row on equal steps
    assert budget(cfg, PiecewiseScheduler(((0, 10, 1.5), (10, None, 0.25)))) == 100
    assert budget(RolloutConfig(max_steps=100, scale_budget=False), FixedScheduler(0.5)) == 100
    assert step_budget(280, 0.7) == 400  # 280 / 0.7 is 400.00000000000006 in floating point
    assert step_budget(280, 0.75) == 374 and step_budget(280, None) == 280 and step_budget(220, 2.0) == 220


class DownPolicy:
    """Moves the gripper straight down at a speed-scaled pace (a real, if simple, chunk policy)."""

    def __init__(self):
        self.calls = []

    def __call__(self, obs, instruction, speed):
        self.calls.append(speed)
        return np.tile([0.0, 0.0, -0.3 * speed, 0.0, 0.0, 0.0, -1.0], (10, 1))


class WatchingPolicy(DownPolicy):
    """A DownPolicy that is also told when an episode begins and shown every observation (as a policy with
    observation history is)."""

    def __init__(self):
        super().__init__()
        self.events = []

    def reset(self):
        self.events.append("reset")

    def observe(self, obs):
        self.events.append(np.array(obs["robot0_eef_pos"]))

    def __call__(self, obs, instruction, speed):
        # the observation a chunk is asked for is the last one the policy was shown
        assert np.array_equal(self.events[-1], obs["robot0_eef_pos"])
        self.events.append("call")
        return super().__call__(obs, instruction, speed)


class BrokenScheduler(FixedScheduler):
    def speed(self, ctx):
        raise RuntimeError("planner down")


@pytest.mark.sim
def test_rollout_executes_k_steps_per_chunk_and_measures_the_gap(libero_object_env):
    e, init = libero_object_env
    policy = DownPolicy()
    out = rollout(e, policy, init, scheduler=FixedScheduler(1.0), config=RolloutConfig(execute_steps=4, max_steps=12))
    assert out["success"] is False and out["error"] is None
    assert out["steps"] == 12 and len(policy.calls) == 3 and out["chunk_speeds"] == [1.0, 1.0, 1.0]
    assert len(out["path"]) == 13
    z = np.array(out["path"])[:, 2]
    assert z[-1] < z[0] - 0.01  # it really moved down
    assert 0 <= out["controller_gap_pos"] < 0.015
    # the soup is never in the basket: its one goal predicate never held
    assert out["goal_final"] == [False] and out["goal_first_step"] == [None] and out["goal_initial"] == [False]


@pytest.mark.sim
def test_a_policy_that_watches_is_reset_once_and_shown_every_observation(libero_object_env):
    e, init = libero_object_env
    policy = WatchingPolicy()
    out = rollout(e, policy, init, scheduler=FixedScheduler(1.0), config=RolloutConfig(execute_steps=4, max_steps=12))
    assert out["error"] is None and out["steps"] == 12
    kinds = [x if isinstance(x, str) else "obs" for x in policy.events]
    # reset, the first observation, then per chunk: the call and its 4 steps' observations
    assert kinds == ["reset", "obs"] + (["call"] + ["obs"] * 4) * 3
    path = np.array(out["path"])
    shown = np.array([x for x in policy.events if not isinstance(x, str)])
    np.testing.assert_array_equal(shown, path)  # one observation per recorded pose, the first included


@pytest.mark.sim
def test_the_record_says_when_each_goal_predicate_first_held(libero_object_env):
    e, init = libero_object_env
    e.reset(init)
    assert e.goal_predicates == [["in", "alphabet_soup_1", "basket_1_contain_region"]]
    assert e.goal_progress() == (False,)
    # the soup put into the basket by hand: the predicate holds, and an episode from that state succeeds at once
    sim = e.sim
    basket = sim.data.body_xpos[sim.model.body_name2id("basket_1_main")].copy()
    adr = sim.model.get_joint_qpos_addr("alphabet_soup_1_joint0")[0]
    sim.data.qpos[adr : adr + 3] = basket + np.array([0.0, 0.0, 0.03])
    sim.forward()
    assert e.goal_progress() == (True,)
    out = rollout(e, DownPolicy(), e.get_sim_state(), scheduler=FixedScheduler(1.0))
    assert out["success"] is True and out["steps"] == 1
    assert out["goal_final"] == [True] and out["goal_first_step"] == [1] and out["goal_initial"] == [True]


@pytest.mark.sim
def test_a_failing_scheduler_never_stops_the_loop(libero_object_env):
    e, init = libero_object_env
    out = rollout(e, DownPolicy(), init, scheduler=BrokenScheduler(0.75), config=RolloutConfig(max_steps=10))
    assert out["scheduler_errors"] == 3 and out["error"] is None
    assert out["scheduler_first_error"] == "RuntimeError: planner down"  # why, not only how often
    assert out["chunk_speeds"] == [0.75, 0.75, 0.75] and out["steps"] == 14  # budget ceil(10 / 0.75)


# ----------------------------------------------------------------------------------- against the env protocol alone
class PointEnv:
    """Exactly the :class:`~tempovla.control.rollout.RolloutEnv` protocol and nothing more: a hand that realises half
    of each requested displacement (5 cm per unit), fingers that move 2 cm a step towards the commanded side, success
    once the hand is ``floor`` (m) down."""

    language_instruction = "reach down"

    def __init__(self, floor=1.0):
        self.resets, self.floor = [], floor

    def reset(self, init_state, *, settle_steps=0):
        self.resets.append(settle_steps)
        self.pos, self.width = np.asarray(init_state[:3], dtype=float).copy(), 0.08
        for _ in range(settle_steps):
            self.step(np.array([0.0] * 6 + [-1.0]))
        return self.obs()

    def step(self, action):
        a = np.asarray(action, dtype=float)
        self.pos = self.pos + 0.5 * 0.05 * np.clip(a[:3], -1, 1)
        self.width = float(np.clip(self.width - 0.02 * np.sign(a[6]), 0.0, 0.08))
        return self.obs(), 0.0, False, {}

    def check_success(self):
        return bool(self.pos[2] <= -self.floor)

    def obs(self):
        return {
            "robot0_eef_pos": self.pos.copy(),
            "robot0_eef_quat": np.array([0.0, 0.0, 0.0, 1.0]),
            "robot0_gripper_qpos": np.array([self.width / 2, -self.width / 2]),
        }


class TargetEnv(PointEnv):
    """A PointEnv that takes absolute targets (``action_mode``): the hand goes half-way to the target each step."""

    action_mode = "absolute"

    def action_limit(self):
        return float("inf")

    def set_speed(self, speed):
        self.speed = speed

    def step(self, action):
        a = np.asarray(action, dtype=float)
        self.pos = self.pos + 0.5 * (a[:3] - self.pos)
        return self.obs(), 0.0, False, {}


class WatchingScheduler(FixedScheduler):
    """Records what it is shown: the contexts, and the policy it is bound to (and when)."""

    def __post_init__(self):
        super().__post_init__()
        self.events = []

    def reset(self):
        self.events.append("reset")

    def bind(self, policy):
        self.events.append(("bind", policy))

    def speed(self, ctx):
        self.events.append(ctx)
        return self.value


def test_the_rollout_drives_any_env_of_the_protocol():
    env, policy = PointEnv(), DownPolicy()
    out = rollout(env, policy, np.zeros(3), scheduler=FixedScheduler(1.0), config=RolloutConfig(4, 12))
    assert out["error"] is None and out["success"] is False and out["steps"] == 12 and env.resets == [10]
    # each step requests 0.3 x 5 cm = 15 mm down and realises half: a gap of exactly 7.5 mm
    assert out["controller_gap_pos"] == pytest.approx(0.0075, rel=1e-9) and out["controller_gap_rot"] == 0.0
    assert np.array(out["path"])[-1, 2] == pytest.approx(-12 * 0.0075)
    assert "goal_final" not in out  # an env without goal_progress records none
    # at 2x each step goes 15 mm down: the 3 cm line is reached at the second step, which ends the episode
    env.floor = 0.03
    out = rollout(
        env, DownPolicy(), np.zeros(3), scheduler=FixedScheduler(2.0), config=RolloutConfig(5, 20, settle_steps=0)
    )
    assert out["success"] is True and out["steps"] == 2 and env.resets[-1] == 0


def test_a_traced_rollout_keeps_every_step_with_the_objects_and_the_clock():
    class ClockedEnv(PointEnv):  # a cube 10 cm below the start and a clock of four 25 ms sub-steps a step
        def obs(self):
            return {**super().obs(), "cube_pos": np.array([0.0, 0.0, -0.1]), "cube_to_eef_pos": np.zeros(3)}

        def reset(self, init_state, *, settle_steps=0):
            self.clock = 0.0
            return super().reset(init_state, settle_steps=settle_steps)

        def step(self, action):
            self.clock += 0.1
            return super().step(action)

        def sim_time(self):
            return self.clock

    out = rollout(
        ClockedEnv(), DownPolicy(), np.zeros(3), scheduler=FixedScheduler(1.0), config=RolloutConfig(4, 8, trace=True)
    )
    trace = out["trace"]
    assert list(trace["objects"]) == ["cube_pos"]  # every object position, not the robot's, not a relative one
    assert len(trace["eef"]) == len(trace["width"]) == len(trace["sim_time"]) == 9 and len(trace["command"]) == 8
    assert trace["eef"] == out["path"] and trace["command"] == [-1.0] * 8 and trace["speed"] == [1.0] * 8
    # the clock counts from the first policy step: the settle steps ran before it
    assert trace["sim_time"] == pytest.approx([0.1 * i for i in range(9)])
    assert trace["gap_pos"] == pytest.approx([0.0075] * 8)
    kept = rollout(
        ClockedEnv(),
        DownPolicy(),
        np.zeros(3),
        scheduler=FixedScheduler(1.0),
        config=RolloutConfig(4, 4, trace=True, trace_objects=("cube_pos",)),
    )
    assert list(kept["trace"]["objects"]) == ["cube_pos"] and "trace" not in rollout(
        PointEnv(), DownPolicy(), np.zeros(3), scheduler=FixedScheduler(1.0), config=RolloutConfig(4, 4)
    )


def test_a_scheduler_is_bound_to_the_policy_and_shown_the_last_chunks_actions():
    env, policy, sched = PointEnv(), DownPolicy(), WatchingScheduler(1.0)
    out = rollout(env, policy, np.zeros(3), scheduler=sched, config=RolloutConfig(4, 10))
    assert sched.events[:2] == ["reset", ("bind", policy)]
    contexts = sched.events[2:]
    assert [c.step for c in contexts] == [0, 4, 8] and out["steps"] == 10
    assert contexts[0].last_actions is None
    chunk = policy(None, "", 1.0)
    for c in contexts[1:]:
        np.testing.assert_array_equal(c.last_actions, chunk[:4])  # the 4 executed, not the 10 predicted


def test_an_env_of_absolute_targets_measures_the_distance_left():
    class TargetPolicy:
        def __call__(self, obs, instruction, speed):  # 4 cm below the hand, for every step of the chunk
            return np.tile(np.r_[obs["robot0_eef_pos"] + [0.0, 0.0, -0.04], [0, 0, 0, -1.0]], (10, 1))

    env = TargetEnv(floor=0.037)
    out = rollout(
        env, TargetPolicy(), np.zeros(3), scheduler=FixedScheduler(1.5), config=RolloutConfig(5, 5, settle_steps=0)
    )
    # the target 4 cm down is approached half-way a step: 2, 1, 0.5 and 0.25 cm are left (success at -3.75 cm)
    assert out["steps"] == 4 and out["success"] is True and env.speed == 1.5
    assert out["controller_gap_pos"] == pytest.approx(np.mean([0.02, 0.01, 0.005, 0.0025]), rel=1e-9)
    assert out["clipped_fraction"] == 0.0  # absolute targets beyond |a| = 1 are poses, not clipped increments


def test_the_safe_and_uncertainty_schedulers_run_a_rollout_and_report_time_per_speed():
    from tempovla.control.safe_speed import SafeSpeedScheduler
    from tempovla.control.uncertainty import UncertaintyScheduler
    from tempovla.eval.metrics import time_at_speed

    class RangedDown(DownPolicy):
        speed_range = (0.5, 2.0)

    # the hand goes down 7.5 mm a step at 1x: below the start height and at transit pace, open: transit at the top
    out = rollout(PointEnv(), RangedDown(), np.zeros(3), scheduler=SafeSpeedScheduler(), config=RolloutConfig(2, 20))
    assert out["error"] is None and out["scheduler_errors"] == 0
    assert out["scheduler"]["phases"][:2] == ["transit", "transit"] and out["chunk_speeds"][:2] == [2.0, 2.0]
    assert time_at_speed([out]) == {"2": 1.0}
    # a policy the uncertainty scheduler cannot sample: every chunk at the fallback, counted, the episode unharmed
    out = rollout(PointEnv(), RangedDown(), np.zeros(3), scheduler=UncertaintyScheduler(), config=RolloutConfig(4, 12))
    assert out["error"] is None and out["steps"] == 12 and out["chunk_speeds"] == [1.0, 1.0, 1.0]
    assert out["scheduler"]["fault_count"] == 3 and out["scheduler"]["faults"]["no_sampler"] == 3
    assert out["scheduler_errors"] == 0  # counted by the scheduler, not raised into the loop


class CountingEnv:
    """A point hand that moves by its actions, shows a 'camera' only on the steps that ask for one, and succeeds at a
    given step: what the rollout asks of an env that renders on request."""

    renders_on_request = True
    language_instruction = "reach"

    def __init__(self, succeed_at: int):
        self.succeed_at, self.rendered, self.t = succeed_at, [], 0

    def _obs(self, render: bool) -> dict:
        obs = {"robot0_eef_pos": np.full(3, float(self.t)), "robot0_eef_quat": np.array([0.0, 0.0, 0.0, 1.0])}
        return {**obs, "agentview_rgb": np.zeros((2, 2, 3), np.uint8)} if render else obs

    def reset(self, init_state, *, settle_steps=0):
        self.t = 0
        return self._obs(True)

    def step(self, action, *, render=True):
        self.t += 1
        if render:
            self.rendered.append(self.t)
        return self._obs(render), 0.0, False, {}

    def check_success(self):
        return self.t >= self.succeed_at


class ImagePolicy(DownPolicy):
    """A DownPolicy that fails on an observation without its camera."""

    def __call__(self, obs, instruction, speed):
        assert "agentview_rgb" in obs, "the policy was shown an observation without its image"
        return super().__call__(obs, instruction, speed)


def test_an_env_that_renders_on_request_renders_each_chunks_last_step_only():
    env, policy = CountingEnv(succeed_at=13), ImagePolicy()
    cfg = RolloutConfig(execute_steps=4, max_steps=40, settle_steps=0, record_path=False)
    rec = rollout(env, policy, np.zeros(1), scheduler=FixedScheduler(1.0), config=cfg)
    assert rec["success"] and rec["steps"] == 13 and rec["error"] is None
    assert env.rendered == [4, 8, 12]  # the policy reads steps 4, 8 and 12; step 13 ends the episode unrendered
    assert len(policy.calls) == 4
