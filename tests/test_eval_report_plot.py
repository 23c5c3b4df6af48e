"""The speed-curve plot of ``tempovla eval`` at a row of 0% and one of 100% (the Wilson bounds at round-off)."""

from pathlib import Path

import pytest

from tempovla.eval.metrics import aggregate, wilson_interval
from tempovla.eval.report import error_bars, plot_speed_curves
from test_eval_aggregate import ep

pytest.importorskip("matplotlib")


def test_rows_at_0_and_100_percent_plot(tmp_path: Path) -> None:
    # 0 of 3 and 10 of 10: the two counts whose Wilson bound falls a hair past the point (low > 0, high < 1), which
    # made the error bars negative and the plot raise after the JSON and the table were written
    assert wilson_interval(0, 3)[0] > 0.0 and wilson_interval(10, 10)[1] < 1.0
    per_episode = [ep("first_run", "fixed:1", False, 300, episode=i) for i in range(3)]
    per_episode += [ep("first_run", "fixed:1.5", True, 200, episode=i) for i in range(10)]
    rows = aggregate(per_episode, ["first_run"], [1.0, 1.5], [])
    assert [r["success_rate"] for r in rows] == [0.0, 1.0]
    out = plot_speed_curves({"results": rows, "per_episode": per_episode}, tmp_path / "eval_speed.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["eval_speed.png"]


def test_error_bars_are_never_negative_and_exact_elsewhere() -> None:
    lo, hi = wilson_interval(0, 3)
    assert error_bars([0.0], [100 * lo], [100 * hi]) == [[0.0], [100 * hi]]
    lo, hi = wilson_interval(7, 10)
    assert error_bars([70.0], [100 * lo], [100 * hi]) == [[70.0 - 100 * lo], [100 * hi - 70.0]]
