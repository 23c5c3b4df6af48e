"""tools/failure_outcomes.py's sorting of a failed pick-and-place, on analytic object paths."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "tools" / "failure_outcomes.py"
spec = importlib.util.spec_from_file_location("failure_outcomes", SCRIPT)
failure_outcomes = importlib.util.module_from_spec(spec)
spec.loader.exec_module(failure_outcomes)

PLACE = np.array([[0.10, 0.20, 0.90]] * 4)


def path(*points):
    return np.array(points, dtype=float)


@pytest.mark.parametrize(
    ("obj", "last_phase", "expected"),
    [
        # rose 2.9 cm at most: below the 3 cm lift
        (path([0, 0, 0.90], [0, 0, 0.929], [0, 0, 0.91], [0, 0, 0.90]), "approach", "not lifted"),
        # lifted and still between closed fingers
        (path([0, 0, 0.90], [0, 0, 1.00], [0.1, 0.2, 1.00], [0.1, 0.2, 0.95]), "carry", "held at the end"),
        # let go 4 cm from the place's centre: within 6 cm
        (path([0, 0, 0.90], [0, 0, 1.00], [0.1, 0.2, 1.00], [0.14, 0.2, 0.91]), "approach", "set down near the place"),
        # let go 6.1 cm from it
        (
            path([0, 0, 0.90], [0, 0, 1.00], [0.1, 0.2, 1.00], [0.1, 0.261, 0.90]),
            "release",
            "dropped away from the place",
        ),
    ],
)
def test_each_outcome_from_its_object_path(obj, last_phase, expected) -> None:
    assert failure_outcomes.outcome(obj, PLACE, last_phase, lift=0.03, near=0.06) == expected


def test_an_object_never_lifted_is_not_lifted_whatever_the_hand_holds() -> None:
    still = path([0, 0, 0.9], [0, 0, 0.9], [0, 0, 0.9], [0, 0, 0.9])
    assert failure_outcomes.outcome(still, PLACE, "carry", lift=0.03, near=0.06) == "not lifted"
