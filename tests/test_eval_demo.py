from tempovla.eval.demo import DemoConfig, summary_markdown, target_checks
from tempovla.eval.evaluate import aggregate
from test_eval_aggregate import ep


def results(fast_steps):
    eps = [ep("tempo", "fixed:1", True, 200), ep("tempo", "fixed:1", True, 200), ep("tempo", "fixed:1", False, 280)]
    eps += [ep("tempo", "fixed:0.5", True, 400), ep("tempo", "fixed:1.5", True, fast_steps)]
    eps += [ep("tempo", "phase", True, 160, speed=1.2), ep("baseline", "fixed:1", True, 210)]
    rows = aggregate(eps, ["tempo"], [0.5, 1.0, 1.5], ["phase"]) + aggregate(eps, ["baseline"], [1.0], [])
    return {"results": rows}


def test_the_demo_targets_are_checked_against_the_issue_thresholds():
    cfg = DemoConfig(speeds=(0.5, 1.0, 1.5))
    good = dict(target_checks(results(fast_steps=140), cfg, total_s=900, budget_s=1200))
    assert all(good.values()) and len(good) == 5  # 1x success, 0.5x, 1.5x, dynamic row, wall time
    bad = target_checks(results(fast_steps=190), cfg, total_s=1300, budget_s=1200)
    failed = [line for line, met in bad if not met]
    assert len(failed) == 2
    assert failed[0].startswith("1.5x: realised Model Ratio 1.05") and failed[1].startswith("wall time 21.7 min")


def test_summary_marks_met_and_unmet_targets():
    cfg = DemoConfig(speeds=(0.5, 1.0, 1.5))
    text = summary_markdown(results(190), cfg, {"total_s": 600, "generate_s": 1, "train_s": 2, "eval_s": 3})
    assert "- [x] success at 1x 67% (target >= 60%)" in text
    assert "- [ ] 1.5x: realised Model Ratio 1.05" in text
    assert "baseline (trained on 1x only) succeeds in 100% at 1x" in text
