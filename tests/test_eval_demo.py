from tempovla.eval.demo import DemoConfig, summary_markdown, target_checks
from tempovla.eval.metrics import aggregate
from test_eval_aggregate import ep


def results(fast_steps, phase_steps=160, phase_ok=True, seen=False):
    eps = [ep("tempo", "fixed:1", True, 200, episode=i, budget=280, seen=seen) for i in range(2)]
    eps += [ep("tempo", "fixed:1", False, 280, episode=2, budget=280)]
    eps += [ep("tempo", "fixed:0.5", True, 400, episode=i, budget=560) for i in range(2)]
    eps += [ep("tempo", "fixed:1.5", True, fast_steps, episode=i, budget=280) for i in range(2)]
    eps += [ep("tempo", "phase", phase_ok, phase_steps, speed=1.2, episode=i, budget=280) for i in range(3)]
    eps += [ep("baseline", "fixed:1", True, 210, budget=280)]
    rows = aggregate(eps, ["tempo"], [0.5, 1.0, 1.5], ["phase"]) + aggregate(eps, ["baseline"], [1.0], [])
    return {"results": rows}


def test_the_demo_targets_are_checked_against_the_issue_thresholds():
    cfg = DemoConfig(speeds=(0.5, 1.0, 1.5))
    good = dict(target_checks(results(fast_steps=140), cfg, total_s=900, budget_s=1200))
    # held out, 1x success, 0.5x, 1.5x, phase success at the 1x budget, phase speed-up, wall time
    assert all(good.values()) and len(good) == 7
    bad = target_checks(results(fast_steps=190, phase_steps=190), cfg, total_s=1300, budget_s=1200)
    failed = [line for line, met in bad if not met]
    assert len(failed) == 3
    assert failed[0].startswith("1.5x: paired Model Ratio 1.05 over 2 pairs")
    assert failed[1].startswith("dynamic (phase): realised speed-up 1.05x paired over 2 initial states")
    assert failed[2].startswith("wall time 21.7 min")


def test_a_dynamic_row_that_loses_success_or_a_leaky_evaluation_fails_its_check():
    cfg = DemoConfig(speeds=(0.5, 1.0, 1.5))
    failed = [line for line, met in target_checks(results(140, phase_ok=False), cfg, 900, 1200) if not met]
    assert any(line.startswith("dynamic (phase): success 0% vs 1x 67%") for line in failed)
    failed = [line for line, met in target_checks(results(140, seen=True), cfg, 900, 1200) if not met]
    assert failed == ["evaluated on held-out initial states: 2 episodes overlap the training data"]


def test_summary_marks_met_and_unmet_targets():
    cfg = DemoConfig(speeds=(0.5, 1.0, 1.5))
    text = summary_markdown(results(190), cfg, {"total_s": 600, "generate_s": 1, "train_s": 2, "eval_s": 3})
    assert "- [x] success at 1x 67% [21, 94] (target >= 60%)" in text
    assert "- [ ] 1.5x: paired Model Ratio 1.05" in text
    assert "baseline (trained on 1x only) succeeds in 100% at 1x" in text
