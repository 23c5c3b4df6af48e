import re

import numpy as np
import pytest

from tempovla.control.schedulers import ChunkContext, PhaseScheduler, make_scheduler


def at(step=0, chunk=0, eef=(0.0, 0.0, 0.5), grip=0.08, obj=(0.0, 0.0, 0.0), basket=None):
    obs = {
        "robot0_eef_pos": np.array(eef),
        "robot0_gripper_qpos": np.array([grip / 2, -grip / 2]),
        "soup_1_pos": np.array(obj),
        "soup_1_to_eef_pos": np.array(obj) - np.array(eef),
    }
    if basket is not None:
        obs["basket_1_pos"] = np.array(basket)
    return ChunkContext(step=step, chunk=chunk, obs=obs, instruction="x")


def test_fixed_and_piecewise():
    assert make_scheduler("fixed:1.25").speed(at()) == 1.25
    pw = make_scheduler("piecewise:0-40:1.5,40-:0.75")
    assert [pw.speed(at(step=s)) for s in (0, 39, 40, 500)] == [1.5, 1.5, 0.75, 0.75]
    assert pw.min_speed() == 0.75


def test_phase_is_fast_far_slow_near_and_slow_while_the_gripper_moves():
    ph = PhaseScheduler(object_keys=("soup_1_pos",))
    assert ph.speed(at(eef=(0, 0, 0.5))) == ph.fast
    assert ph.speed(at(eef=(0, 0, 0.10))) == ph.medium
    assert ph.speed(at(eef=(0, 0, 0.03))) == ph.slow
    assert ph.speed(at(eef=(0, 0, 0.12), grip=0.02)) == ph.slow  # closing within `far` of an object: contact
    assert ph.speed(at(eef=(0, 0, 0.12), grip=0.02)) == ph.medium  # closed and still: the distance decides again
    ph.reset()
    ph.speed(at(eef=(0, 0, 0.5), grip=0.04))
    assert ph.speed(at(eef=(0, 0, 0.5), grip=0.08)) == ph.fast  # opening in free space (episode start) is transit


def test_phase_options_set_the_tiers():
    ph = make_scheduler("phase:fast=3,medium=2,slow=1,far=0.3", object_keys=["soup_1_pos"])
    assert (ph.fast, ph.medium, ph.slow, ph.far, ph.near) == (3.0, 2.0, 1.0, 0.3, 0.07)
    assert ph.name == "phase:fast=3,medium=2,slow=1,far=0.3" and ph.min_speed() == 1.0
    assert ph.speed(at(eef=(0, 0, 0.2))) == 2.0  # inside the widened far radius


def test_phase_carrying_a_held_object_is_transit_until_the_target_is_near():
    ph = PhaseScheduler()  # every absolute *_pos key; the *_to_eef_pos offsets are not positions
    ph.speed(at(eef=(0, 0, 0.02), grip=0.03, obj=(0, 0, 0), basket=(0.4, 0, 0)))
    carrying = at(eef=(0.1, 0, 0.1), grip=0.03, obj=(0.1, 0, 0.08), basket=(0.4, 0, 0))
    assert ph.speed(carrying) == ph.fast
    arriving = at(eef=(0.37, 0, 0.05), grip=0.03, obj=(0.37, 0, 0.03), basket=(0.4, 0, 0))
    assert ph.speed(arriving) == ph.slow
    # the same pose with open fingers: the object beside the hand is not held, it is about to be grasped
    ph.reset()
    assert ph.speed(at(eef=(0.1, 0, 0.1), grip=0.08, obj=(0.1, 0, 0.08), basket=(0.4, 0, 0))) == ph.slow


def test_phase_carry_sets_the_speed_of_a_held_object_in_transit_only():
    ph = make_scheduler("phase:fast=2,carry=1.25")
    assert (ph.fast, ph.carry, ph.min_speed()) == (2.0, 1.25, 0.75)
    ph.speed(at(eef=(0, 0, 0.02), grip=0.03, obj=(0, 0, 0), basket=(0.4, 0, 0)))
    assert ph.speed(at(eef=(0.1, 0, 0.1), grip=0.03, obj=(0.1, 0, 0.08), basket=(0.4, 0, 0))) == 1.25  # carrying
    assert ph.speed(at(eef=(0.3, 0, 0.1), grip=0.03, obj=(0.3, 0, 0.08), basket=(0.4, 0, 0))) == ph.medium  # nearing
    assert ph.speed(at(eef=(0.1, 0, 0.1), grip=0.03, obj=(0.1, 0, 0.08))) == 1.25  # nothing else to watch
    # empty-handed in free space is the fast tier, not the carry one
    assert ph.speed(at(eef=(0.1, 0, 0.5), grip=0.03, obj=(0.1, 0, 0.0), basket=(0.4, 0, 0))) == 2.0
    assert make_scheduler("phase:fast=2").carry == 2.0  # unset: carrying is as fast as transit


def test_phase_pinched_slows_the_carry_of_an_object_held_thin_only():
    ph = make_scheduler("phase:fast=2,pinched=1")
    assert (ph.carry, ph.pinched, ph.pinched_width) == (2.0, 1.0, 0.02)
    for grip, want in ((0.004, 1.0), (0.05, 2.0)):  # a bowl's rim pinched; a can held across
        ph.reset()
        ph.speed(at(eef=(0, 0, 0.02), grip=grip, obj=(0, 0, 0), basket=(0.4, 0, 0)))
        assert ph.speed(at(eef=(0.1, 0, 0.1), grip=grip, obj=(0.1, 0, 0.08), basket=(0.4, 0, 0))) == want
    # pinched thin or not, an empty hand in free space is the fast tier and the target near is medium
    assert ph.speed(at(eef=(0.1, 0, 0.5), grip=0.004, obj=(0.1, 0, 0.0), basket=(0.4, 0, 0))) == 2.0
    assert ph.speed(at(eef=(0.3, 0, 0.1), grip=0.004, obj=(0.3, 0, 0.08), basket=(0.4, 0, 0))) == ph.medium
    assert make_scheduler("phase:carry=1.25").pinched == 1.25  # unset: as any carry
    with pytest.raises(ValueError, match=re.escape("pinched_width=0.1, open_width=0.07")):
        PhaseScheduler(pinched_width=0.1)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("fixd:1", "did you mean 'fixed'"),
        ("fixed:fast", "bad fixed speed 'fast'"),
        ("fixed:-1", "positive finite number, got -1.0"),
        ("piecewise:0-40:1.5", "must be open-ended"),
        ("piecewise:0-40:1.5,50-:1", "starts at step 50, expected 40"),
        ("piecewise:0-40", "bad piecewise range '0-40'"),
        ("phase:2", "bad phase option '2'"),
        ("phase:fastt=2", "key one of fast, medium, slow, carry, pinched, far, near"),
        ("phase:carry=0", "phase scheduler carry speed"),
        ("phase:pinched=-2", "phase scheduler pinched speed"),
        ("phase:fast=quick", "bad number 'quick' for phase option 'fast'"),
        ("phase:fast=-1", "phase scheduler fast speed"),
    ],
)
def test_bad_specs_are_named(spec, message):
    with pytest.raises(ValueError, match=message):
        make_scheduler(spec)


def test_the_finger_rules_are_shared_and_every_kind_is_named():
    from tempovla.control.safe_speed import SafeSpeedScheduler
    from tempovla.control.schedulers import GRIP_EPS, SCHEDULER_KINDS, finger_width, fingers_moved

    assert finger_width({"robot0_gripper_qpos": np.array([0.039, -0.0395])}) == pytest.approx(0.0785, rel=1e-12)
    assert not fingers_moved(0.05, None) and not fingers_moved(0.05, 0.05 + 0.99 * GRIP_EPS)
    assert fingers_moved(0.05, 0.0521) and fingers_moved(0.0521, 0.05)
    phase, safe = PhaseScheduler(), SafeSpeedScheduler()
    assert (phase.grip_eps, phase.open_width, phase.pinched_width) == (
        safe.grip_eps,
        safe.open_width,
        safe.pinched_width,
    )
    assert SCHEDULER_KINDS == ("fixed", "piecewise", "phase", "safe", "uncertainty", "vlm")
    with pytest.raises(ValueError, match="expected one of fixed:S, piecewise:RANGES, phase, safe, uncertainty, vlm"):
        make_scheduler("quick")
    # a context carries the executed actions of the last chunk; older callers that do not pass them get None
    assert at().last_actions is None
