"""Execution-side controller presets on the real LIBERO simulator."""

import numpy as np
import pytest

from tempovla.sim.controller import CONTROLLER_PRESETS, ControllerPreset, controller_preset, jerk


def test_presets_and_speed_matching():
    matched = CONTROLLER_PRESETS["matched"]
    assert matched.at_speed(1.0)[:2] == (1, 150.0)
    n, kp, kd = matched.at_speed(2.0)
    assert (n, kp) == (2, 600.0) and kd == pytest.approx(2 * np.sqrt(600.0))
    assert CONTROLLER_PRESETS["default"].at_speed(3.0)[:2] == (1, 150.0)
    with pytest.raises(ValueError, match="did you mean 'matched'"):
        controller_preset("matchd")
    with pytest.raises(ValueError, match="action_range must be >= 1"):
        ControllerPreset("x", action_range=0.5)


def test_jerk_of_a_constant_velocity_path_is_zero():
    assert jerk(np.outer(np.arange(10.0), [1, 0, 0])) == pytest.approx(0.0)
    assert jerk(np.outer(np.arange(10.0) ** 3, [1, 0, 0]), dt=1.0) == pytest.approx(6.0)


@pytest.mark.sim
def test_matched_preset_runs_substeps_and_restores_the_policy_step(libero_object_env):
    from tempovla.sim.controller import ControlledEnv

    e, init = libero_object_env
    ce = ControlledEnv(e, "matched")
    ce.reset(init)
    ce.set_speed(2.0)
    assert ce.action_limit() == 8.0
    assert ce.raw.robots[0].controller.kp[0] == 600.0
    t0 = ce.raw.cur_time
    for _ in range(3):
        ce.step(np.array([0.0, 0.0, 1.6, 0.0, 0.0, 0.0, -1.0]))
    assert ce.control_gap["n"] == 6  # two controller steps per policy step at 2x
    assert ce.raw.cur_time - t0 == pytest.approx(3 * 0.05, abs=1e-6)  # each policy step still lasts 0.05 s
    assert ce.raw.control_timestep == pytest.approx(0.05)
    ce.reset(init)  # robosuite rebuilds the controller at reset: the preset is re-applied
    assert ce.raw.robots[0].controller.kp[0] == 600.0


@pytest.mark.sim
def test_make_controlled_env_wraps_every_preset_but_the_default():
    pytest.importorskip("libero")
    from tempovla.sim.controller import ControlledEnv, make_controlled_env
    from tempovla.sim.env import LiberoEnv

    bare = make_controlled_env("libero_object", 0)
    wide = make_controlled_env("libero_object", 0, "wide")
    try:
        assert type(bare) is LiberoEnv
        assert isinstance(wide, ControlledEnv) and wide.preset.name == "wide" and wide.action_limit() == 4.0
    finally:
        bare.close()
        wide.close()
    with pytest.raises(ValueError, match="did you mean 'wide'"):
        make_controlled_env("libero_object", 0, "wid")
