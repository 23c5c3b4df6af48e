import numpy as np
import pytest

from tempovla.data import bundled_path, read_episodes


@pytest.fixture(scope="session")
def handover_actions() -> list[np.ndarray]:
    """The real bimanual teleoperation demos bundled with tempovla (robosuite 1.4 TwoArmHandover)."""
    return [ep.actions for ep in read_episodes(bundled_path("handover"), load_obs=False)]


@pytest.fixture(scope="module")
def libero_object_env():
    """A real LIBERO env (libero_object task 0) and its first fixed initial state, shared by a test module."""
    pytest.importorskip("libero")
    from tempovla.sim.env import init_states, make_env

    env = make_env("libero_object", 0)
    yield env, init_states("libero_object", 0)[0]
    env.close()
