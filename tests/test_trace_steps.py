"""benchmarks/trace_steps.py: the wrapper that counts each call's recorded steps, and its undoing."""

from types import SimpleNamespace

import pytest

from scripts import load_script


@pytest.fixture(scope="module")
def ts():
    return load_script("benchmarks/trace_steps.py")


class Recorder:
    """Just what the wrapper reads: ``rec.actions``, appended to by the calls."""

    def __init__(self) -> None:
        self.rec = SimpleNamespace(actions=[])

    def step(self, n: int) -> None:
        self.rec.actions.extend([0] * n)

    def pick(self) -> bool:
        self.step(3)
        self.line_up()
        self.step(2)
        return True

    def line_up(self) -> None:
        self.step(4)

    def pick_place(self) -> None:
        self.step(1)
        self.pick()
        self.step(5)


def test_each_call_logs_its_depth_first_step_and_length_and_the_originals_come_back(ts):
    log: list[tuple[int, str, int, int]] = []
    original = Recorder.pick
    restore = ts.instrument(Recorder, ("pick_place", "pick", "line_up", "not_a_method"), log)
    r = Recorder()
    r.step(7)
    r.pick_place()
    assert sorted(log, key=lambda row: (row[2], row[0])) == [
        (0, "pick_place", 7, 15),
        (1, "pick", 8, 9),
        (2, "line_up", 11, 4),
    ]
    assert r.pick() is True  # the wrapped call's value is passed on
    restore()
    assert Recorder.pick is original and not hasattr(Recorder, "not_a_method")
