"""How an expert demo ends (issue 15, libero_10 replay traces): once the goal has held SUCCESS_HOLD steps past its
first success (robosuite's and LIBERO's collection rule), not at the first successful step. Fast checks on a stub
environment; the slow one records a real libero_10 demo."""

from __future__ import annotations

import importlib.util
from types import SimpleNamespace

import numpy as np
import pytest

from tempovla.expert.primitives import SUCCESS_HOLD, Expert, TaskDone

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


def test_the_demo_ends_success_hold_steps_after_the_first_success() -> None:
    ex = _expert(set(range(5, 100)))
    with pytest.raises(TaskDone):
        ex.hold(60)
    # the first successful step is the 5th action; recording ends SUCCESS_HOLD steps after it, not at it
    assert len(ex.rec.actions) == 5 + SUCCESS_HOLD


def test_a_lapse_restarts_the_count() -> None:
    ex = _expert(set(range(2, 8)) | set(range(9, 100)))  # the goal lapses at step 8
    with pytest.raises(TaskDone):
        ex.hold(60)
    assert len(ex.rec.actions) == 9 + SUCCESS_HOLD


def test_a_goal_that_never_holds_long_enough_does_not_end_the_recording() -> None:
    ex = _expert({k for k in range(100) if k % SUCCESS_HOLD})  # holds SUCCESS_HOLD - 1 steps in a row at most
    ex.hold(60)
    assert len(ex.rec.actions) == 60


@needs_libero
@pytest.mark.sim
@pytest.mark.slow
def test_a_libero_10_demo_ends_released_with_the_goal_held() -> None:
    """libero_10 task 0 (two cans into the basket), one fresh placement: the demo's last SUCCESS_HOLD + 1 steps all
    hold the goal, and no earlier step does."""
    from tempovla.expert.generate import placement_seed
    from tempovla.expert.run import run_expert
    from tempovla.sim.env import make_env

    env = make_env("libero_10", 0)
    try:
        init = env.sample_init_state(placement_seed(2, 0, 0))
        res = run_expert(env, init, np.random.default_rng([2, 0, 0]), max_steps=1200)
    finally:
        env.close()
    assert res.success
    assert (res.rewards[-(SUCCESS_HOLD + 1) :] > 0).all()
    assert not (res.rewards[: -(SUCCESS_HOLD + 1)] > 0).any()


def test_generate_records_the_rule_and_refuses_to_mix_endings(tmp_path: object) -> None:
    """A finished attempt recorded under another ending (an older tempovla stopped at the first success) is not
    reused; a failed one is (it failed under either rule)."""
    from pathlib import Path

    from tempovla.expert.generate import RESUME_DEFAULTS, RESUME_KEYS, GenerateConfig, _check_shard

    cfg = GenerateConfig("libero_10", 1, str(tmp_path))
    assert cfg.success_hold == SUCCESS_HOLD and "success_hold" in RESUME_KEYS and RESUME_DEFAULTS["success_hold"] == 0
    shard = Path(str(tmp_path)) / "attempt_00000.npz"
    cases = ((True, None, True), (True, 0, True), (True, SUCCESS_HOLD, False), (False, None, False))
    for success, hold, refused in cases:
        arrays = {"success": np.array(success), "init_index": np.array(-1), "init_state": np.zeros(3)}
        if hold is not None:
            arrays["success_hold"] = np.array(hold)
        np.savez(shard, **arrays)
        with np.load(shard) as z:
            if refused:
                with pytest.raises(ValueError, match="past its first success"):
                    _check_shard(cfg, shard, z)
            else:
                _check_shard(cfg, shard, z)
    with pytest.raises(ValueError, match="success_hold"):
        GenerateConfig("libero_10", 1, str(tmp_path), success_hold=-1)


@needs_libero
@pytest.mark.sim
def test_a_placement_that_throws_an_object_is_named_as_the_reason_not_the_expert() -> None:
    from tempovla.expert.generate import episode_rng, placement_seed
    from tempovla.expert.primitives import THROWN_REASON
    from tempovla.expert.run import run_expert
    from tempovla.sim.env import make_env

    # libero_spatial task 8, seed 31: LIBERO's sampler puts the bowl into the plate at attempt 5 (the bowl leaves the
    # table in the settle steps, over a metre); attempt 0 keeps every object where it was put
    env = make_env("libero_spatial", 8)
    try:
        thrown = run_expert(env, env.sample_init_state(placement_seed(31, 8, 5)), episode_rng(31, 8, 5), max_steps=5)
        calm = run_expert(env, env.sample_init_state(placement_seed(31, 8, 0)), episode_rng(31, 8, 0), max_steps=5)
    finally:
        env.close()
    assert not thrown.success and thrown.reason == THROWN_REASON
    assert not calm.success and calm.reason == "step budget"


@needs_libero
@pytest.mark.sim
def test_a_bottle_set_onto_the_wine_racks_cradle_is_aimed_as_it_hangs_at_the_release() -> None:
    from tempovla.expert.generate import episode_rng, placement_seed
    from tempovla.expert.run import run_expert
    from tempovla.sim.env import make_env

    # libero_goal task 9, seed 31, attempt 1: the bottle shifts 1.8 cm in the fingers during the carry; aimed with the
    # offset read before it, it was let go off the 2.4-cm cradle and fell (the attempt then ran out of steps)
    env = make_env("libero_goal", 9)
    try:
        result = run_expert(env, env.sample_init_state(placement_seed(31, 9, 1)), episode_rng(31, 9, 1))
    finally:
        env.close()
    assert result.success and len(result.actions) < 300
