"""How an expert demo ends (issue 15, libero_10 replay traces): after the goal has held SUCCESS_HOLD steps once the
skills are done, not at its first successful step. Fast checks on a stub environment; the slow one records a real
libero_10 demo."""

from __future__ import annotations

import importlib.util
from types import SimpleNamespace

import numpy as np
import pytest

from tempovla.sim.experts import SUCCESS_HOLD, Expert, TaskDone

HAS_LIBERO = importlib.util.find_spec("libero") is not None
needs_libero = pytest.mark.skipif(not HAS_LIBERO, reason="needs the sim extra: pip install -e '.[sim]'")


class StubEnv:
    """Just what ``Expert`` touches: a goal that holds at the steps listed in ``success``."""

    def __init__(self, success: set[int]) -> None:
        self.sim = SimpleNamespace(model=SimpleNamespace(_model=None), data=SimpleNamespace(_data=None))
        self.success, self.t = success, 0

    def get_sim_state(self) -> np.ndarray:
        return np.array([float(self.t)])

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, dict]:
        self.t += 1
        return {}, float(self.check_success()), False, {}

    def check_success(self) -> bool:
        return self.t in self.success


def _expert(success: set[int]) -> Expert:
    return Expert(StubEnv(success), np.random.default_rng(0))  # type: ignore[arg-type]


def test_a_goal_reached_during_a_skill_does_not_end_the_recording() -> None:
    ex = _expert(set(range(3, 100)))
    ex.hold(40)  # the skill goes on (release, retreat): every step is recorded
    assert len(ex.rec.actions) == 40 and ex.success_run == 38


def test_once_the_skills_are_done_the_demo_ends_after_the_goal_held_success_hold_more_steps() -> None:
    ex = _expert(set(range(5, 100)))
    ex.finishing = True
    with pytest.raises(TaskDone):
        ex.hold(60)
    # the first successful step is step 5 (the 5th action); recording ends SUCCESS_HOLD steps after it
    assert len(ex.rec.actions) == 5 + SUCCESS_HOLD


def test_a_lapse_restarts_the_count() -> None:
    ex = _expert(set(range(2, 8)) | set(range(9, 100)))  # the goal lapses at step 8
    ex.finishing = True
    with pytest.raises(TaskDone):
        ex.hold(60)
    assert len(ex.rec.actions) == 9 + SUCCESS_HOLD


def test_finishing_after_a_long_success_ends_at_the_next_step() -> None:
    ex = _expert(set(range(1, 100)))
    ex.hold(30)
    ex.finishing = True
    with pytest.raises(TaskDone):
        ex.hold(10)
    assert len(ex.rec.actions) == 31


@needs_libero
@pytest.mark.sim
@pytest.mark.slow
def test_a_libero_10_demo_ends_released_with_the_goal_held() -> None:
    """libero_10 task 0 (two cans into the basket), one fresh placement: the demo's last SUCCESS_HOLD + 1 steps all
    hold the goal and the last command opens the gripper (the can was let go, not still held at first contact)."""
    from tempovla.sim.env import make_env
    from tempovla.sim.experts import run_expert
    from tempovla.sim.generate import placement_seed

    env = make_env("libero_10", 0)
    try:
        init = env.sample_init_state(placement_seed(2, 0, 0))
        res = run_expert(env, init, np.random.default_rng([2, 0, 0]), max_steps=1200)
    finally:
        env.close()
    assert res.success
    assert (res.rewards[-(SUCCESS_HOLD + 1) :] > 0).all()
    assert res.actions[-1, 6] < 0
