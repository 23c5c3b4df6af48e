"""The sub-task indicator (``goal_progress``) on the real simulator: emitted by the env, rebuilt from stored states."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("libero.libero", reason="needs the sim extra: pip install -e '.[sim]'")

from tempovla.data.episodes import Episode
from tempovla.sim.goal_episodes import with_goal_progress
from tempovla.sim.goal_state import GOAL_PROGRESS_KEY, progress_vector

pytestmark = pytest.mark.sim


def test_progress_vector_pads_the_goal_and_refuses_nothing_it_can_hold():
    np.testing.assert_array_equal(progress_vector((True, False)), [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(progress_vector(()), [0.0, 0.0, 0.0])
    assert progress_vector((True,) * 4) is None  # more predicates than slots: no key


def _soup_in_basket(env) -> None:
    sim = env.sim
    basket = sim.data.body_xpos[sim.model.body_name2id("basket_1_main")].copy()
    adr = sim.model.get_joint_qpos_addr("alphabet_soup_1_joint0")[0]
    sim.data.qpos[adr : adr + 3] = basket + np.array([0.0, 0.0, 0.03])
    sim.forward()


def test_the_env_emits_the_indicator_and_stored_states_give_it_back(libero_object_env):
    env, init = libero_object_env
    obs = env.reset(init)
    np.testing.assert_array_equal(obs[GOAL_PROGRESS_KEY], [0.0, 0.0, 0.0])
    before = env.get_sim_state()
    _soup_in_basket(env)
    after = env.get_sim_state()
    obs, _, _, _ = env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
    np.testing.assert_array_equal(obs[GOAL_PROGRESS_KEY], [1.0, 0.0, 0.0])
    attrs = {"suite": "libero_object", "task_index": 0}
    ep = Episode("demo_0", np.zeros((2, 7)), obs={}, states=np.stack([before, after]), attrs=attrs)
    (out,) = with_goal_progress([ep])
    np.testing.assert_array_equal(out.obs[GOAL_PROGRESS_KEY], [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert with_goal_progress([out])[0] is out  # already there: untouched
    with pytest.raises(ValueError, match=r"'demo_0' has no simulator states"):
        with_goal_progress([Episode("demo_0", np.zeros((2, 7)), attrs=attrs)])
    with pytest.raises(ValueError, match=r"'demo_0' names no LIBERO task"):
        with_goal_progress([Episode("demo_0", np.zeros((2, 7)), states=ep.states)])
