import numpy as np
import pytest

from tempovla.data import bundled_path, read_episodes


@pytest.fixture(scope="session")
def handover_actions() -> list[np.ndarray]:
    """The real bimanual teleoperation demos bundled with tempovla (robosuite 1.4 TwoArmHandover)."""
    return [ep.actions for ep in read_episodes(bundled_path("handover"), load_obs=False)]
