"""LiberoEnv's fast physics path (``LiberoEnv._fast_physics``) changes no observation and no simulation result.

The env skips the controller's repeated ``sim.forward()`` of every sub-step and runs ``mj_step2`` on the stages already
forwarded; robosuite's own path (``_fast_physics(False)``) must give bit-identical observations and MuJoCo states.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("libero.libero", reason="needs the sim extra: pip install -e '.[sim]'")

from tempovla.sim.env import init_states, make_env

pytestmark = pytest.mark.sim


def fixed_actions(n: int = 100) -> np.ndarray:
    """Random motion, then down onto the table (contacts), a closed gripper, and up again."""
    actions = np.clip(np.random.default_rng(0).normal(0.0, 0.5, (n, 7)), -1, 1)
    actions[20:45, 2] = -0.9
    actions[45:70, 6] = 1.0
    actions[70:90, 2] = 0.8
    return actions


@pytest.fixture(scope="module")
def env():
    e = make_env("libero_object", 0)
    yield e
    e.close()


def run(env, fast: bool, init_state: np.ndarray, actions: np.ndarray) -> dict[str, list]:
    env._fast_physics(fast)
    try:
        obs = env.reset(init_state)
        out: dict[str, list] = {"state": [obs["state"]], "sim": [env.get_sim_state()], "warmstart": [], "reward": []}
        for a in actions:
            obs, reward, _, _ = env.step(a)
            out["state"].append(obs["state"])
            out["sim"].append(env.get_sim_state())
            out["warmstart"].append(np.array(env.sim.data.qacc_warmstart))
            out["reward"].append(reward)
        return out
    finally:
        env._fast_physics(True)


def test_fast_physics_is_on_by_default(env) -> None:
    assert "step" in vars(env.sim) and "_pre_action" in vars(env.raw)


def test_fast_physics_gives_bit_identical_rollouts(env) -> None:
    init = init_states("libero_object", 0)[0]
    actions = fixed_actions()
    slow = run(env, False, init, actions)
    fast = run(env, True, init, actions)
    for key in slow:
        assert len(slow[key]) == len(fast[key])
        for k, (a, b) in enumerate(zip(slow[key], fast[key], strict=True)):
            np.testing.assert_array_equal(a, b, err_msg=f"{key} differs at step {k}")
    assert env.sim.data.ncon > 0  # contacts: the constraint solver and its warm start were exercised


def test_fast_physics_off_restores_robosuite(env) -> None:
    env._fast_physics(False)
    try:
        assert "forward" not in vars(env.sim) and "step" not in vars(env.sim) and "_pre_action" not in vars(env.raw)
    finally:
        env._fast_physics(True)
