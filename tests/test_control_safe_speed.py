"""The free-space scheduler: phases read off the robot's own state, on hand-made states and recorded sequences."""

import re

import numpy as np
import pytest

from tempovla.control.safe_speed import RobotState, SafeSpeedScheduler, robot_phase
from tempovla.control.schedulers import ChunkContext, make_scheduler

OPEN, CLOSE = -1.0, 1.0


@pytest.mark.parametrize(
    ("state", "phase"),
    [
        # an empty open hand: free space near the start height whatever its pace, else by its pace
        (RobotState(width=0.08), "transit"),  # the first chunk, at the start pose
        (RobotState(width=0.08, pace=0.0, drop=0.03, grip_command=OPEN), "transit"),  # paused high above the scene
        (RobotState(width=0.08, pace=0.007, drop=0.15, grip_command=OPEN), "transit"),
        (RobotState(width=0.08, pace=0.003, drop=0.15, grip_command=OPEN), "approach"),
        (RobotState(width=0.08, pace=0.0005, drop=0.15, grip_command=OPEN), "align"),
        (RobotState(width=0.08, drop=0.15), "approach"),  # no pace yet, below the start: not known to be free
        # after aligning, the descent onto the object at transit pace is the approach
        (RobotState(width=0.08, pace=0.007, drop=0.15, grip_command=OPEN, aligned=True), "approach"),
        # the fingers in motion while the hand is slow: contact
        (RobotState(width=0.05, width_change=-0.02, pace=0.0, drop=0.2, grip_command=CLOSE), "grasp"),
        (RobotState(width=0.06, width_change=0.03, pace=0.0, drop=0.2, grip_command=OPEN), "release"),
        (RobotState(width=0.08, pace=0.0, drop=0.2, grip_command=CLOSE, grip_switched=True), "grasp"),  # not yet
        (RobotState(width=0.05, width_change=-0.02, drop=0.2), "grasp"),  # no command known: the width says
        # ... but not while the hand flies at transit pace (a policy opening its fingers on the way)
        (RobotState(width=0.078, width_change=0.004, pace=0.008, drop=0.1, grip_command=OPEN), "transit"),
        # something held: carried at transit pace, thin or firm; set down or lifted off slowly
        (RobotState(width=0.063, pace=0.006, drop=0.1, grip_command=CLOSE), "carry"),
        (RobotState(width=0.004, pace=0.006, drop=0.1, grip_command=CLOSE), "pinched"),
        (RobotState(width=0.063, pace=0.001, drop=0.1, grip_command=CLOSE), "place"),
        (RobotState(width=0.063, pace=0.006, drop=-0.1, grip_command=CLOSE), "carry"),  # above the start: still held
        # a closed fist holds nothing: moving it low is pushing; high up it is free space
        (RobotState(width=0.001, pace=0.006, drop=0.2, grip_command=CLOSE), "push"),
        (RobotState(width=0.001, pace=0.006, drop=0.0, grip_command=CLOSE), "transit"),
        (RobotState(width=0.001, pace=0.0005, drop=0.2, grip_command=CLOSE), "align"),
    ],
)
def test_the_phase_of_a_robot_state(state, phase):
    assert robot_phase(state) == phase


def test_the_thresholds_are_the_rules_edges():
    # exactly at the transit pace is transit; just below is the approach
    assert robot_phase(RobotState(width=0.08, pace=0.004, drop=0.2, grip_command=OPEN)) == "transit"
    assert robot_phase(RobotState(width=0.08, pace=0.0039, drop=0.2, grip_command=OPEN)) == "approach"
    assert robot_phase(RobotState(width=0.08, pace=0.0039, drop=0.2, grip_command=OPEN), transit_pace=0.003) == (
        "transit"
    )
    # a width change of exactly grip_eps is still; just over it moves
    held = dict(width=0.05, pace=0.0, drop=0.2, grip_command=CLOSE)
    assert robot_phase(RobotState(width_change=-0.002, **held)) == "place"
    assert robot_phase(RobotState(width_change=-0.0021, **held)) == "grasp"
    # the empty fist's line: 2.5 mm holds nothing, 3 mm holds a bowl's rim
    assert robot_phase(RobotState(width=0.0025, pace=0.006, drop=0.2, grip_command=CLOSE)) == "push"
    assert robot_phase(RobotState(width=0.003, pace=0.006, drop=0.2, grip_command=CLOSE)) == "pinched"


def obs(eef, width):
    return {"robot0_eef_pos": np.asarray(eef, float), "robot0_gripper_qpos": np.array([width / 2, -width / 2])}


def chunk_actions(grip, n=5):
    return np.tile([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, grip], (n, 1))


def play(scheduler, frames, speeds=None):
    """Ask ``scheduler`` at chunk boundaries 5 steps apart; ``frames`` are (eef, width, gripper command of the chunk
    just executed, or None at the first). Returns the speeds chosen."""
    scheduler.reset()
    out = []
    for i, (eef, width, grip) in enumerate(frames):
        history = tuple((speeds or [1.0] * len(frames))[:i])
        ctx = ChunkContext(5 * i, i, obs(eef, width), "x", history, None if grip is None else chunk_actions(grip))
        out.append(scheduler.speed(ctx))
    return out


# A pick and place in the robot's own terms: start above the scene, travel down at 7 mm per step, hover and align,
# descend onto the object, close the fingers, lift it and carry it, set it down and open the fingers.
EPISODE = [
    ((0.0, 0.0, 1.00), 0.078, None),  # the start pose
    ((0.035, 0.0, 1.00), 0.079, OPEN),  # 7 mm / step, level
    ((0.07, 0.0, 0.97), 0.079, OPEN),  # still high: 3 cm down
    ((0.10, 0.0, 0.94), 0.079, OPEN),  # 6 cm down at transit pace
    ((0.11, 0.0, 0.93), 0.079, OPEN),  # slowing: 2.8 mm / step
    ((0.112, 0.0, 0.93), 0.079, OPEN),  # aligning: 0.4 mm / step
    ((0.112, 0.0, 0.895), 0.079, OPEN),  # the descent onto the object, 7 mm / step: after aligning, approach
    ((0.112, 0.0, 0.895), 0.079, CLOSE),  # the command turns to close
    ((0.112, 0.0, 0.895), 0.040, CLOSE),  # the fingers close on it
    ((0.112, 0.0, 0.896), 0.040, CLOSE),  # held, still
    ((0.112, 0.0, 0.93), 0.040, CLOSE),  # lifted at 7 mm / step: carried
    ((0.15, 0.0, 0.95), 0.040, CLOSE),
    ((0.20, 0.0, 0.95), 0.040, CLOSE),
    ((0.202, 0.0, 0.95), 0.040, CLOSE),  # set down slowly
    ((0.202, 0.0, 0.95), 0.060, OPEN),  # released
    ((0.202, 0.0, 0.99), 0.079, OPEN),  # away up, at 8 mm / step, 1 cm below the start
]
PHASES = [
    "transit",
    "transit",
    "transit",
    "transit",
    "approach",
    "align",
    "approach",
    "grasp",
    "grasp",
    "place",
    "carry",
    "carry",
    "carry",
    "place",
    "release",
    "transit",
]


def test_a_pick_and_place_runs_free_space_fast_and_contact_slow():
    safe = SafeSpeedScheduler(fast=3.0, medium=2.0, slow=1.0)
    speeds = play(safe, EPISODE)
    assert safe.stats()["phases"] == PHASES
    want = {"transit": 3.0, "approach": 2.0, "align": 1.0, "grasp": 1.0, "place": 1.0, "carry": 3.0, "release": 1.0}
    assert speeds == [want[p] for p in PHASES]
    assert safe.stats()["phase_chunks"] == {
        "grasp": 2,
        "release": 1,
        "carry": 3,
        "place": 2,
        "transit": 5,
        "approach": 2,
        "align": 1,
    }
    # a thin hold of the same carry is the pinched tier (medium unless set)
    thin = [(eef, 0.004 if 8 <= i <= 13 else w, g) for i, (eef, w, g) in enumerate(EPISODE)]
    assert play(SafeSpeedScheduler(fast=3.0, medium=2.0, slow=1.0), thin)[10:13] == [2.0, 2.0, 2.0]
    assert play(SafeSpeedScheduler(fast=3.0, medium=2.0, pinched=1.25), thin)[10:13] == [1.25] * 3


def test_the_pace_is_read_in_1x_terms_and_objects_are_never_read():
    # the same 7 mm per step of travel, executed at 2x, is a 3.5 mm 1x pace: the approach, not transit
    frames = [((0.0, 0.0, 1.0), 0.079, None), ((0.0, 0.0, 0.9), 0.079, OPEN), ((0.035, 0.0, 0.9), 0.079, OPEN)]
    s1 = SafeSpeedScheduler(fast=3.0, medium=2.0)
    play(s1, frames, speeds=[1.0, 1.0, 1.0])
    s2 = SafeSpeedScheduler(fast=3.0, medium=2.0)
    play(s2, frames, speeds=[1.0, 2.0, 2.0])
    assert s1.stats()["phases"][-1] == "transit" and s2.stats()["phases"][-1] == "approach"
    # object positions in the observation change nothing (a vision policy's robot has none)
    a, b = SafeSpeedScheduler(), SafeSpeedScheduler()
    a.reset(), b.reset()
    for i, (eef, width, grip) in enumerate(EPISODE):
        plain = ChunkContext(5 * i, i, obs(eef, width), "x", (1.0,) * i, None if grip is None else chunk_actions(grip))
        seen = {**obs(eef, width), "soup_1_pos": np.asarray(eef) + 0.01, "basket_1_pos": np.zeros(3)}
        with_objects = ChunkContext(5 * i, i, seen, "x", (1.0,) * i, plain.last_actions)
        assert a.speed(plain) == b.speed(with_objects)


def test_a_closed_fist_pushes_at_medium_below_the_start_and_travels_fast_above_it():
    # the gripper closed from the start (pushing a plate), the hand travelling at 7 mm per step, then low, pushing
    frames = [((0.0, 0.0, 1.0), 0.001, None), ((0.035, 0.0, 1.0), 0.001, CLOSE), ((0.035, 0.0, 0.9), 0.001, CLOSE)]
    frames += [((0.035 * i, 0.0, 0.9), 0.001, CLOSE) for i in (2, 3)]
    safe = SafeSpeedScheduler(fast=3.0, medium=2.0, slow=1.0)
    assert play(safe, frames) == [3.0, 3.0, 2.0, 2.0, 2.0]  # 10 cm down, a fist is pushing (or about to)
    assert safe.stats()["phases"] == ["transit", "transit", "push", "push", "push"]


class RangedPolicy:
    def __init__(self, lo, hi):
        self.speed_range = (lo, hi)

    def __call__(self, obs, instruction, speed):  # pragma: no cover - not called here
        raise AssertionError


def test_the_tiers_come_from_the_policys_speed_range():
    safe = SafeSpeedScheduler()
    assert (safe.min_speed(), safe._speeds["transit"], safe._speeds["approach"]) == (1.0, 2.0, 1.5)  # unknown: 2x
    safe.bind(RangedPolicy(0.5, 2.0))
    assert safe._speeds["transit"] == safe._speeds["carry"] == 2.0 and safe._speeds["approach"] == 1.5
    assert safe._speeds["pinched"] == 1.5 and safe._speeds["grasp"] == 1.0 and safe.fallback == 1.0
    safe.bind(RangedPolicy(0.25, 4.0))
    assert safe._speeds["transit"] == 3.0 and safe._speeds["approach"] == 2.0  # at most 3 unless set
    safe.bind(RangedPolicy(0.5, 1.5))
    assert safe._speeds["transit"] == 1.5 and safe._speeds["approach"] == 1.25
    # a tier the policy cannot run is clamped into its range, never asked of it
    fast4 = SafeSpeedScheduler(fast=4.0, slow=0.5)
    fast4.bind(RangedPolicy(0.75, 2.0))
    assert fast4._speeds["transit"] == 2.0 and fast4._speeds["grasp"] == 0.75 and fast4.fallback == 0.75
    assert fast4.stats()["speed_range"] == [0.75, 2.0]
    fast4.bind(RangedPolicy(0.25, 4.0))
    assert fast4._speeds["transit"] == 4.0


def test_safe_specs_and_their_errors():
    safe = make_scheduler("safe:fast=3,carry=2.5,pinched=1.25,medium=2,slow=1,pace=0.005,high=0.08")
    assert isinstance(safe, SafeSpeedScheduler) and safe.name.startswith("safe:")
    assert (safe.fast, safe.carry, safe.pinched, safe.medium, safe.slow, safe.pace, safe.high) == (
        3.0,
        2.5,
        1.25,
        2.0,
        1.0,
        0.005,
        0.08,
    )
    assert make_scheduler("safe").name == "safe"
    for spec, message in [
        ("safe:fastt=2", "bad safe option 'fastt=2'.*key one of fast, carry, pinched, medium, slow, pace, high"),
        ("safe:fast=quick", "bad number 'quick' for safe option 'fast'"),
        ("safe:slow=0", "safe scheduler slow speed"),
        ("safe:pace=0.001", re.escape("approach_pace <= pace, got approach_pace=0.0015, pace=0.001")),
        ("saf", "did you mean 'safe'"),
    ]:
        with pytest.raises(ValueError, match=message):
            make_scheduler(spec)
