import subprocess
import sys
import time

import pytest

from tempovla.eval.demo import DemoConfig, summary_markdown, target_checks, wait_all
from tempovla.eval.metrics import aggregate
from test_eval_aggregate import ep


def results(fast_steps, phase_steps=160, phase_ok=True, seen=False, two_steps=None, safe_steps=None):
    """Aggregated rows of a small evaluation: 1x succeeds in 3 of 4 (episodes 0, 1, 3 in 200 steps); a 2x row and
    a safe row where their step counts are given (episodes 0, 1, 3 succeed)."""
    eps = [ep("tempo", "fixed:1", True, 200, episode=i, budget=280, seen=seen) for i in range(2)]
    eps += [ep("tempo", "fixed:1", False, 280, episode=2, budget=280)]
    eps += [ep("tempo", "fixed:1", True, 200, episode=3, budget=280)]
    eps += [ep("tempo", "fixed:0.5", True, 400, episode=i, budget=560) for i in range(2)]
    eps += [ep("tempo", "fixed:1.5", True, fast_steps, episode=i, budget=280) for i in range(2)]
    eps += [ep("tempo", "phase", phase_ok, phase_steps, speed=1.2, episode=i, budget=280) for i in range(3)]
    eps += [ep("baseline", "fixed:1", True, 210, budget=280)]
    speeds, schedulers = [0.5, 1.0, 1.5], ["phase"]
    for cond, steps in (("fixed:2", two_steps), ("safe", safe_steps)):
        if steps is not None:
            eps += [ep("tempo", cond, i != 2, steps if i != 2 else 280, episode=i, budget=280) for i in range(4)]
            if cond == "fixed:2":
                speeds = [*speeds, 2.0]
            else:
                schedulers = [*schedulers, "safe"]
    rows = aggregate(eps, ["tempo"], speeds, schedulers) + aggregate(eps, ["baseline"], [1.0], [])
    return {"results": rows}


def test_the_demo_targets_are_checked_against_the_issue_thresholds():
    cfg = DemoConfig(speeds=(0.5, 1.0, 1.5))
    good = dict(target_checks(results(fast_steps=140), cfg, total_s=900, budget_s=1200))
    # held out, 1x success, 0.5x, 1.5x, the fastest scheduled row, phase success at the 1x budget, phase speed-up,
    # wall time
    assert len(good) == 8 and [line for line, met in good.items() if not met] == [
        "fastest scheduled row within 5 points of 1x: phase, realised speed-up 1.25x (target >= 2x)"
    ]
    bad = target_checks(results(fast_steps=190, phase_steps=190), cfg, total_s=1300, budget_s=1200)
    failed = [line for line, met in bad if not met]
    assert len(failed) == 4
    assert failed[0].startswith("1.5x: paired Model Ratio 1.05 over 2 pairs")
    assert failed[2].startswith("dynamic (phase): realised speed-up 1.05x paired over 2 initial states")
    assert failed[3].startswith("wall time 21.7 min")


def test_the_2x_row_and_the_fastest_scheduled_row_that_keeps_its_success():
    cfg = DemoConfig()
    assert 2.0 in cfg.speeds and cfg.schedulers == ("phase", "safe")
    checks = dict(target_checks(results(140, two_steps=100, safe_steps=95), cfg, 900, 1200))
    # 2x: 200 / 100 on the three states both rows solved; safe: 200 / 95 at 1x's 75% success
    tail = "(target >= 1.9), success 75% vs 1x 75% (target >= 1x minus 5 points)"
    assert checks[f"2x: paired Model Ratio 2.00 over 3 pairs {tail}"]
    assert checks["fastest scheduled row within 5 points of 1x: safe, realised speed-up 2.11x (target >= 2x)"]
    slow = dict(target_checks(results(140, two_steps=120, phase_ok=False), cfg, 900, 1200))
    assert not slow[f"2x: paired Model Ratio 1.67 over 3 pairs {tail}"]
    assert not slow["fastest scheduled row within 5 points of 1x: none (every scheduled row lost more than 5 points)"]


def test_a_dynamic_row_that_loses_success_or_a_leaky_evaluation_fails_its_check():
    cfg = DemoConfig(speeds=(0.5, 1.0, 1.5))
    failed = [line for line, met in target_checks(results(140, phase_ok=False), cfg, 900, 1200) if not met]
    assert any(line.startswith("dynamic (phase): success 0% vs 1x 75%") for line in failed)
    failed = [line for line, met in target_checks(results(140, seen=True), cfg, 900, 1200) if not met]
    assert failed[0] == "evaluated on held-out initial states: 2 episodes overlap the training data"
    assert failed[1:] == ["fastest scheduled row within 5 points of 1x: phase, realised speed-up 1.25x (target >= 2x)"]


def test_summary_marks_met_and_unmet_targets():
    cfg = DemoConfig(speeds=(0.5, 1.0, 1.5))
    text = summary_markdown(results(190), cfg, {"total_s": 600, "generate_s": 1, "train_s": 2, "eval_s": 3})
    assert "- [x] success at 1x 75% [30, 95] (target >= 75%)" in text
    assert "- [ ] 1.5x: paired Model Ratio 1.05" in text
    assert "baseline (trained on 1x only) succeeds in 100% at 1x" in text


def test_the_1x_target_is_75_percent_and_the_demo_budget_rule_is_checked():
    import pytest

    cfg = DemoConfig(speeds=(0.5, 1.0, 1.5))
    three = results(140)
    three["results"] = [r for r in three["results"]]
    one = next(r for r in three["results"] if r["policy"] == "tempo" and r["speed"] == 1.0)
    one.update(success_rate=0.74, success_ci=[0.6, 0.85])
    failed = [line for line, met in target_checks(three, cfg, 900, 1200) if not met]
    assert failed[0] == "success at 1x 74% [60, 85] (target >= 75%)"
    with pytest.raises(ValueError, match="unknown demo budget 'libro'"):
        DemoConfig(budget="libro")


def test_the_pace_matched_budget_is_libero_s_rule_on_other_data():
    import pytest

    from tempovla.eval.config import pace_matched_budget

    # LIBERO's own longest demos give LIBERO's own budgets back
    assert [pace_matched_budget(s, n) for s, n in [("libero_object", 254), ("libero_spatial", 193)]] == [280, 220]
    assert pace_matched_budget("libero_object", 412) == 455  # ceil(280 * 412 / 254) = ceil(454.17)
    assert pace_matched_budget("libero_10", 1010) == 1040
    with pytest.raises(ValueError, match="no LIBERO budget for suite 'libero_100'"):
        pace_matched_budget("libero_100", 10)
    with pytest.raises(ValueError, match="longest_demo must be >= 1 step, got 0"):
        pace_matched_budget("libero_object", 0)


def test_the_budget_of_a_dataset_comes_from_its_longest_demo(tmp_path):
    import numpy as np

    from tempovla.data.episodes import Episode, write_episodes
    from tempovla.eval.config import data_budget

    eps = [Episode(f"demo_{i}", np.zeros((n, 7), np.float32)) for i, n in enumerate((100, 412, 250))]
    write_episodes(tmp_path / "d.hdf5", eps, compression=None)
    assert data_budget("libero_object", tmp_path / "d.hdf5") == (455, 412)


def test_wait_all_dates_each_process_by_its_own_end_and_names_a_failure(tmp_path):
    def start(code: str, name: str):
        log = tmp_path / f"{name}.log"
        return subprocess.Popen([sys.executable, "-c", code], stdout=log.open("w"), stderr=subprocess.STDOUT), log

    t0 = time.perf_counter()
    # the slow one first: waiting on them in turn would date the quick one by the slow one's end
    ended = wait_all({"slow": start("import time; time.sleep(1.5)", "slow"), "quick": start("pass", "quick")}, 0.05)
    assert set(ended) == {"slow", "quick"}
    assert ended["quick"] < ended["slow"]
    assert ended["slow"] - t0 >= 1.5
    failing = start("import sys; print('bad value 7'); sys.exit(3)", "bad")
    with pytest.raises(RuntimeError, match="stage 'bad' failed") as err:
        wait_all({"bad": failing}, 0.05)
    assert "bad value 7" in str(err.value)


def test_the_vision_demo_reads_cameras_and_proprioception_and_targets_70_percent():
    from tempovla.eval.demo import VISION_CAMERAS, VISION_STATE_KEYS

    cfg = DemoConfig(speeds=(0.5, 1.0, 1.5)).with_vision()
    assert cfg.vision and cfg.preset == "vision" and cfg.train_steps == 1500
    assert DemoConfig().with_vision().speeds == (0.5, 0.75, 1.0, 1.25, 1.5)
    assert DemoConfig().with_vision().schedulers == ("phase",)
    assert VISION_CAMERAS == ("agentview_rgb", "eye_in_hand_rgb") and all(
        k.startswith("robot0_") for k in VISION_STATE_KEYS
    )
    three = results(140)
    one = next(r for r in three["results"] if r["policy"] == "tempo" and r["speed"] == 1.0)
    one.update(success_rate=0.72, success_ci=[0.6, 0.85])
    checks = dict(target_checks(three, cfg, 900, 1800))
    assert checks["success at 1x 72% [60, 85] (target >= 70%)"] is True
    text = summary_markdown(three, cfg, {"total_s": 900, "generate_s": 1, "train_s": 2, "eval_s": 3})
    assert "`tempovla demo --vision`" in text and "two cameras and the robot's hand pose and gripper only" in text
    assert "wall time 15.0 min (target <= 30 min)" in text


def test_the_absolute_demo_trains_on_targets_to_3x_and_tracks_them():
    cfg = DemoConfig().with_absolute()
    assert cfg.targets == "absolute" and cfg.controller == "track_ff" and DemoConfig().controller == "default"
    assert cfg.speeds == (0.5, 1.0, 1.5, 2.0, 3.0) and cfg.train_speeds == (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
    assert cfg.quick().train_speeds == cfg.train_speeds  # --quick evaluates fewer speeds of the same policy
    with pytest.raises(ValueError, match="'relative'"):
        DemoConfig(targets="relative")
    text = summary_markdown(results(140), cfg, {"total_s": 600, "generate_s": 1, "train_s": 2, "eval_s": 3})
    assert "`tempovla demo --targets absolute`" in text and "executed by `--controller track_ff`" in text
    assert "wall time 10.0 min (target <= 20 min)" in text
