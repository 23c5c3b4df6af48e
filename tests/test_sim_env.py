"""The LIBERO wrapper on the real simulator: determinism, state layout, bad input, config location."""

from __future__ import annotations

import os

import numpy as np
import pytest

pytest.importorskip("libero.libero", reason="needs the sim extra: pip install -e '.[sim]'")

from tempovla.sim.env import cache_dir, init_states, make_env, task_info

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def env():
    e = make_env("libero_object", 0)
    yield e
    e.close()


def test_config_lives_in_the_project_cache(env) -> None:
    assert os.environ["LIBERO_CONFIG_PATH"] == str(cache_dir() / "libero")


def test_task_index_out_of_range() -> None:
    with pytest.raises(ValueError, match=r"task index 10 out of range for libero_object: valid indices 0\.\.9"):
        task_info("libero_object", 10)


def test_fixed_initial_states() -> None:
    states = init_states("libero_object", 0)
    assert states.shape[0] == 50 and states.dtype == np.float64


def test_state_vector_layout(env) -> None:
    obs = env.reset(init_states("libero_object", 0)[0])
    assert obs["state"].dtype == np.float32 and obs["state"].shape == (env.state_dim,)
    start = 0
    for key, width in env.state_keys:
        np.testing.assert_array_equal(obs["state"][start : start + width], obs[key].astype(np.float32))
        start += width
    assert "alphabet_soup_1_pos" in dict(env.state_keys) and "basket_1_quat" in dict(env.state_keys)


def test_reset_is_deterministic_whatever_ran_before(env) -> None:
    """An episode must not depend on what the process simulated before (generate is bit-identical per seed)."""
    s0, s1 = init_states("libero_object", 0)[:2]
    rng = np.random.default_rng(0)
    actions = np.clip(rng.normal(0, 0.5, (15, 7)), -1, 1)

    def run(state: np.ndarray) -> np.ndarray:
        env.reset(state)
        np.testing.assert_array_equal(env.get_sim_state(), state)
        for a in actions:
            env.step(a)
        return env.get_sim_state()

    first = run(s0)
    run(s1)  # something else in between
    np.testing.assert_array_equal(run(s0), first)
