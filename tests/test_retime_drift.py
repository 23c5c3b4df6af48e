"""benchmarks/retime_drift.py: the per-segment split of a re-timed replay's drift."""

import numpy as np
import pytest

from scripts import load_script


@pytest.fixture(scope="module")
def rd():
    return load_script("benchmarks/retime_drift.py")


def seg(n: int, dx: float, grip: float) -> np.ndarray:
    a = np.zeros((n, 7))
    a[:, 0] = dx
    a[:, 6] = grip
    return a


def test_classify_grip_motion_and_contact(rd):
    moving = np.ones(10, int)
    # 10 steps at 0.4 ask 20 cm; the free hand would realise FREE_GAIN of it (5.4 cm)
    assert rd.classify(seg(10, 0.4, -1.0), moving, 0.054) == "open-move"
    assert rd.classify(seg(10, 0.4, 1.0), moving, 0.054) == "held-move"
    # under half of what the free hand realises: pushed into something
    assert rd.classify(seg(10, 0.4, 1.0), moving, 0.5 * rd.FREE_GAIN * 0.2 - 1e-4) == "held-blocked"
    assert rd.classify(seg(10, 0.4, 1.0), moving, 0.5 * rd.FREE_GAIN * 0.2 + 1e-4) == "held-move"
    # under 1 cm asked is never blocked; mostly still frames make a still segment
    assert rd.classify(seg(10, 0.001, -1.0), np.zeros(10, int), 0.0) == "open-still"


def test_summarise_means_per_class(rd):
    rows = [
        {"class": "held-move", "length": 10, "error_cm": {"0.5": [3.0, 4.0, 0.0]}},
        {"class": "held-move", "length": 20, "error_cm": {"0.5": [0.0, 0.0, -1.0]}},
        {"class": "open-still", "length": 6, "error_cm": {"0.5": [0.0, 0.0, 0.0]}},
    ]
    out = rd.summarise(rows, [0.5])
    assert out["held-move"]["segments"] == 2
    assert out["held-move"]["mean_length"] == 15.0
    assert out["held-move"]["abs_0.5"] == 3.0  # (5 + 1) / 2
    assert out["held-move"]["signed_0.5"] == [1.5, 2.0, -0.5]
    assert out["open-still"]["abs_0.5"] == 0.0


@pytest.mark.sim
def test_snapshot_restore_branches_bit_for_bit(rd):
    """A branch from a saved state repeats exactly after another branch ran (robosuite's qpos/qvel-only restore does
    not: the solver's warm start and the actuators' ctrl carry over)."""
    pytest.importorskip("libero.libero", reason="needs the sim extra: pip install -e '.[sim]'")
    from tempovla.sim.env import SETTLE_STEPS, init_states, make_env

    env = make_env("libero_10", 0)
    try:
        env.reset(init_states("libero_10", 0)[0], settle_steps=SETTLE_STEPS)
        snap = rd._snapshot(env)
        rd._restore(env, snap)
        first = rd._execute(env, seg(12, 0.5, -1.0), hold=5)
        rd._restore(env, snap)
        other = rd._execute(env, seg(12, -0.8, -1.0), hold=5)
        rd._restore(env, snap)
        again = rd._execute(env, seg(12, 0.5, -1.0), hold=5)
    finally:
        env.close()
    assert np.linalg.norm(other - first) > 0.05  # the other branch went elsewhere
    np.testing.assert_array_equal(again, first)
