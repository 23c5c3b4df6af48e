import math

import pytest

from tempovla.eval.metrics import aggregate, mcnemar_p, paired_ratio, wilson_interval
from tempovla.eval.report import markdown_table


def ep(policy, cond, success, steps, task=0, gap=0.01, speed=1.0, faults=0, episode=0, budget=None, seen=False):
    return {
        "policy": policy,
        "condition": cond,
        "success": success,
        "steps": steps,
        "suite": "libero_object",
        "task": task,
        "episode": episode,
        "init_state_index": episode,
        "budget": budget,
        "seen_in_training": seen,
        "controller_gap_pos": gap,
        "controller_gap_rot": 2 * gap,
        "clipped_fraction": 0.0,
        "mean_speed": speed,
        "error": None,
        "scheduler_errors": 0,
        "scheduler": {"fault_count": faults, "blocked_s": 0.5},
    }


def test_wilson_interval_matches_the_closed_form():
    # 7 of 10: p = 0.7, z = 1.96; the textbook Wilson interval is (0.3968, 0.8922)
    lo, hi = wilson_interval(7, 10)
    assert lo == pytest.approx(0.39678, abs=1e-4) and hi == pytest.approx(0.89224, abs=1e-4)
    # 10 of 10 is not the degenerate (1, 1) of the normal approximation
    lo, hi = wilson_interval(10, 10)
    assert hi == pytest.approx(1.0, abs=1e-12) and lo == pytest.approx(10 / (10 + 1.959963984540054**2), abs=1e-12)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(0, 0) == (0.0, 1.0)
    # symmetric: k of n mirrors n - k of n
    lo, hi = wilson_interval(3, 20)
    lo2, hi2 = wilson_interval(17, 20)
    assert lo == pytest.approx(1 - hi2) and hi == pytest.approx(1 - lo2)
    with pytest.raises(ValueError, match="successes=11, n=10"):
        wilson_interval(11, 10)


def test_paired_ratio_uses_only_initial_states_that_succeed_at_both_speeds():
    one = [
        ep("a", "fixed:1", True, 100, episode=0),
        ep("a", "fixed:1", True, 300, episode=1),
        ep("a", "fixed:1", False, 280, episode=2),
    ]
    fast = [
        ep("a", "fixed:1.5", True, 60, episode=0),
        ep("a", "fixed:1.5", False, 280, episode=1),
        ep("a", "fixed:1.5", True, 80, episode=2),
    ]
    # only state 0 succeeds at both: 100 / 60; the unpaired ratio would be 200 / 70
    assert paired_ratio(one, fast) == (pytest.approx(100 / 60), 1)
    assert paired_ratio(one, [ep("a", "fixed:1.5", False, 280)]) == (None, 0)
    # the same episode index of another task is another pair
    assert paired_ratio(one, [ep("a", "fixed:1.5", True, 50, task=1, episode=0)]) == (None, 0)


def test_model_ratio_is_steps_at_1x_over_steps_at_s_on_successes():
    eps = [
        ep("a", "fixed:1", True, 150, episode=0, budget=280),
        ep("a", "fixed:1", True, 170, episode=1, budget=280),
        ep("a", "fixed:1", False, 280, episode=2, budget=280),
        ep("a", "fixed:1.5", True, 100, episode=0, budget=280),
        ep("a", "fixed:1.5", False, 280, episode=1, budget=280),
        ep("a", "fixed:1.5", True, 90, episode=2, budget=280),
        ep("a", "phase", True, 120, speed=1.3, faults=2, episode=1, budget=280),
        ep("a", "phase", True, 100, speed=1.3, episode=2, budget=280),
    ]
    rows = aggregate(eps, ["a"], [1.0, 1.5], ["phase"], {"a": {1.5: 1.49}})
    one, fast, dyn = rows
    assert one["success_rate"] == pytest.approx(2 / 3) and one["steps"] == 160 and one["model_ratio"] == 1.0
    assert one["success_ci"] == list(wilson_interval(2, 3)) and one["budget"] == 280
    assert fast["success_rate"] == pytest.approx(2 / 3) and fast["data_ratio"] == 1.49
    assert fast["model_ratio"] == pytest.approx(160 / 95)  # the paper's: each mean over its own successes
    assert fast["model_ratio_paired"] == pytest.approx(150 / 100) and fast["n_pairs"] == 1  # state 0 only
    # the dynamic row's speed-up is paired against the 1x row: state 1 (170 / 120); state 2 failed at 1x
    assert dyn["speed"] == "dynamic" and dyn["realised_speedup"] == pytest.approx(170 / 120) and dyn["n_pairs"] == 1
    assert dyn["model_ratio"] == pytest.approx(160 / 110)
    assert dyn["scheduler_faults"] == 2 and dyn["train_eval_overlap"] == 0
    assert one["per_suite"]["libero_object"]["episodes"] == 3
    table = markdown_table({"results": rows})
    lo, hi = wilson_interval(2, 3)
    assert (
        f"| a | - | 1.5x | 66.7 [{100 * lo:.0f}, {100 * hi:.0f}] | 3 | 95 | 280 | 1.68 (+0.19) | 1.50 (1) | 1.49 |"
        in table
    )
    assert "realised speed-up 1.42x over its 1x row (paired, 1 initial states)" in table
    # a scheduled row with nothing to pair with (no 1x row, or no state that succeeded in both) says so
    alone = markdown_table({"results": [{**dyn, "realised_speedup": None, "n_pairs": 0}]})
    assert "a with phase: no realised speed-up (no initial state succeeded both here and in a 1x row" in alone


def test_rows_record_their_budget_and_overlap_with_the_training_data():
    eps = [
        ep("a", "fixed:0.75", True, 300, budget=374, episode=0, seen=True),
        ep("a", "fixed:0.75", True, 310, budget=374, episode=1),
    ]
    (row,) = aggregate(eps, ["a"], [0.75], [])
    assert row["budget"] == 374 and row["train_eval_overlap"] == 1
    assert "| a | - | 0.75x * |" in markdown_table({"results": [row]})
    assert "not held out: a fixed:0.75: 1 of 2 episodes" in markdown_table({"results": [row]})
    unknown = aggregate([{**eps[0], "seen_in_training": None}], ["a"], [0.75], [])[0]
    assert unknown["train_eval_overlap"] is None
    mixed = aggregate([eps[0], {**eps[1], "budget": 400}], ["a"], [0.75], [])[0]
    assert mixed["budget"] is None  # never one number for two budgets


def test_episodes_that_raised_are_marked_and_named():
    eps = [
        {**ep("a", "fixed:1", False, 0, episode=0), "error": "TypeError: reshape() takes exactly 1 argument"},
        {**ep("a", "fixed:1", False, 0, episode=1), "error": "ValueError: later"},
        ep("a", "fixed:1", True, 120, episode=2),
    ]
    (row,) = aggregate(eps, ["a"], [1.0], [])
    assert row["errors"] == 2 and row["first_error"].startswith("TypeError")
    table = markdown_table({"results": [row]})
    assert "| a | - | 1x ! | 33.3" in table
    assert "a fixed:1: 2 of 3 (the first: TypeError: reshape() takes exactly 1 argument)" in table
    clean = markdown_table({"results": aggregate([eps[2]], ["a"], [1.0], [])})
    assert "!" not in clean


def test_no_success_at_1x_leaves_the_ratio_undefined():
    rows = aggregate([ep("a", "fixed:1", False, 280), ep("a", "fixed:2", True, 90)], ["a"], [1.0, 2.0], [])
    assert rows[0]["steps"] is None and rows[1]["model_ratio"] is None
    assert rows[1]["model_ratio_paired"] is None and rows[1]["n_pairs"] == 0


def test_the_eval_budget_rule_is_written_once_and_recorded():
    from tempovla.control.rollout import BUDGET_RULE
    from tempovla.eval.config import EvalConfig, protocol

    cfg = EvalConfig(suite="libero_object", speeds=(0.5, 0.75, 1.0, 2.0), schedulers=("phase",))
    assert [cfg.budget(c) for c in cfg.conditions] == [560, math.ceil(280 / 0.75), 280, 280, 280]
    assert EvalConfig(suite="libero_spatial", max_steps=100, speeds=(0.5,)).budget("fixed:0.5") == 200
    proto = protocol(cfg)
    assert proto["budget_rule"] == BUDGET_RULE and proto["budgets"]["phase"] == 280 and proto["settle_steps"] == 10
    assert proto["settle_action"] == [0, 0, 0, 0, 0, 0, -1] and proto["settle_counted_in_steps"] is False


def _run_dir(tmp_path, name, speeds):
    import json

    from tempovla.policy.config import CHECKPOINT_VERSION, ModelConfig, TrainConfig
    from tempovla.policy.train import FORMAT

    run = tmp_path / name
    run.mkdir()
    cfg = {
        "format": FORMAT,
        "version": CHECKPOINT_VERSION,
        "model": ModelConfig(state_dim=4).to_dict(),
        "train": TrainConfig(data="d", speeds=speeds).to_dict(),
    }
    (run / "config.json").write_text(json.dumps(cfg))
    return run


def test_a_single_speed_baseline_runs_at_its_training_speed_only(tmp_path):
    from tempovla.eval.config import EvalConfig
    from tempovla.eval.jobs import policy_conditions

    cfg = EvalConfig(speeds=(0.5, 1.0, 1.5), schedulers=("phase",))
    tempo = _run_dir(tmp_path, "tempo", (0.5, 1.0, 1.5))
    base = _run_dir(tmp_path, "base", (1.0,))
    assert policy_conditions(tempo, cfg) == ["fixed:0.5", "fixed:1", "fixed:1.5", "phase"]
    assert policy_conditions(base, cfg) == ["fixed:1"]
    everywhere = EvalConfig(speeds=(0.5, 1.0), single_speed_everywhere=True)
    assert policy_conditions(base, everywhere) == ["fixed:0.5", "fixed:1"]
    with pytest.raises(ValueError, match="trained on speed 1 only"):
        policy_conditions(base, EvalConfig(speeds=(0.5, 1.5)))


def test_first_episode_is_kept_and_a_negative_one_is_refused():
    from tempovla.eval.config import EvalConfig

    assert EvalConfig(first_episode=20).first_episode == 20
    with pytest.raises(ValueError, match="first_episode must be >= 0, got -1"):
        EvalConfig(first_episode=-1)


def test_the_camera_renders_for_image_policies_and_the_vlm_only():
    from tempovla.eval.jobs import needs_camera

    assert not needs_camera((), "fixed:1") and not needs_camera((), "phase")
    assert needs_camera(("agentview_rgb",), "fixed:1")
    assert needs_camera((), "vlm")


def test_a_dynamic_row_reports_the_share_of_steps_at_each_speed():
    slow_then_fast = {**ep("a", "phase", True, 8), "step_speeds": [0.75] * 2 + [1.5] * 6}
    all_fast = {**ep("a", "phase", False, 2), "step_speeds": [1.5, 1.5]}
    rows = aggregate([ep("a", "fixed:1", True, 10), slow_then_fast, all_fast], ["a"], [1.0], ["phase"])
    assert rows[1]["time_at_speed"] == {"0.75": 0.2, "1.5": 0.8}
    assert "Time at each speed: 0.75x 20%, 1.5x 80%." in markdown_table({"results": rows})
    assert aggregate([ep("a", "phase", True, 8)], ["a"], [], ["phase"])[0]["time_at_speed"] is None


def test_pairs_are_episodes_so_states_reused_past_50_are_not_merged():
    one = [ep("a", "fixed:1", True, 100, episode=0), ep("a", "fixed:1", True, 200, episode=50)]
    fast = [ep("a", "fixed:1.5", True, 50, episode=0), ep("a", "fixed:1.5", True, 150, episode=50)]
    for e in one + fast:
        e["init_state_index"] = 0  # episodes 0 and 50 share fixed state 0, with other noise seeds
    assert paired_ratio(one, fast) == (pytest.approx(150 / 100), 2)


def test_a_condition_given_twice_is_refused():
    from tempovla.eval.config import EvalConfig

    with pytest.raises(ValueError, match=r"condition 'fixed:0\.5' is given twice"):
        EvalConfig(speeds=(0.5, 1.0), schedulers=("fixed:0.5",))


def test_a_log_torn_twice_still_resumes(tmp_path):
    import json

    from tempovla.eval.config import RESULTS_VERSION
    from tempovla.eval.episodes_log import LOG_FORMAT, EpisodesLog, read_log

    header = {"format": LOG_FORMAT, "version": RESULTS_VERSION, "config": {"seed": 0}}
    path = tmp_path / "x.episodes.jsonl"
    rec = {"policy": "a", "condition": "fixed:1", "task": 0, "episode": 0, "seed": 0}
    path.write_text(json.dumps(header) + "\n" + json.dumps(rec) + "\n" + '{"policy": "a", "cond')  # killed mid-write
    for episode in (1, 2):
        assert set(read_log(path, header)) == {("a", "fixed:1", 0, e, 0) for e in range(episode)}
        log = EpisodesLog(path, header, append=True)  # the resumed run appends, and is killed mid-write again
        log.write([{**rec, "episode": episode}])
        log.file.write('{"torn')
        log.close()
    assert set(read_log(path, header)) == {("a", "fixed:1", 0, e, 0) for e in range(3)}
    with pytest.raises(ValueError, match="written with seed=0, this run has seed=1"):
        read_log(path, {**header, "config": {"seed": 1}})
    with pytest.raises(ValueError, match="not a tempovla episodes log"):
        read_log(tmp_path / "y.jsonl", header) if (tmp_path / "y.jsonl").write_text('{"format": "x"}\n') else None


def test_time_at_speed_keys_are_the_canonical_spelling_and_alike_spellings_add_up():
    from tempovla.eval.metrics import time_at_speed

    episodes = [{"step_speeds": [1.0, 1.0, 1.00001, 1 / 3]}, {"step_speeds": [0.33333333]}]
    assert time_at_speed(episodes) == pytest.approx({"0.3333": 0.4, "1": 0.6}, abs=1e-12)


def test_a_longer_budget_also_reports_the_successes_within_the_reference_budget():
    eps = [
        ep("a", "fixed:1", True, 200, episode=0, budget=420),
        ep("a", "fixed:1", True, 280, episode=1, budget=420),  # exactly at the reference budget: counted
        ep("a", "fixed:1", True, 281, episode=2, budget=420),
        ep("a", "fixed:1", False, 420, episode=3, budget=420),
        ep("a", "fixed:0.5", True, 500, episode=0, budget=840),
        ep("a", "fixed:0.5", True, 561, episode=1, budget=840),
    ]
    rows = aggregate(eps, ["a"], [1.0, 0.5], [], reference_budgets={"fixed:1": 280, "fixed:0.5": 560})
    one, half = (next(r for r in rows if r["condition"] == c) for c in ("fixed:1", "fixed:0.5"))
    assert one["success_rate"] == 0.75 and one["within_reference_budget"]["successes"] == 2
    assert one["within_reference_budget"]["success_rate"] == 0.5 and one["within_reference_budget"]["budget"] == 280
    assert one["within_reference_budget"]["success_ci"] == list(wilson_interval(2, 4))
    assert half["within_reference_budget"]["successes"] == 1
    table = markdown_table({"results": rows})
    assert "Within LIBERO's own budget" in table and "| a | 1x | 280 | 50.0 [15, 85] (2/4) |" in table
    # under the reference budget itself (LIBERO's default), nothing extra
    same = aggregate([ep("a", "fixed:1", True, 200, budget=280)], ["a"], [1.0], [], reference_budgets={"fixed:1": 280})
    assert same[0]["within_reference_budget"] is None
    assert "Within LIBERO's own budget" not in markdown_table({"results": same})


def test_a_served_policy_has_no_data_ratio_even_at_1x():
    eps = [ep("run", "fixed:1", True, 200), ep("run", "fixed:1.5", True, 140)]
    eps += [ep("served", "fixed:1", True, 200), ep("served", "fixed:1.5", True, 140)]
    ratios = {"run": {1.0: 1.0, 1.5: 1.46}, "served": {1.0: None, 1.5: None}}
    table = aggregate(eps, ["run", "served"], [1.0, 1.5], [], ratios)
    rows = {(r["policy"], r["speed"]): r["data_ratio"] for r in table}
    assert rows == {("run", 1.0): 1.0, ("run", 1.5): 1.46, ("served", 1.0): None, ("served", 1.5): None}


def test_exact_mcnemar_p_values():
    # 11 vs 9 discordant pairs: 2 * P(X <= 9), X ~ Binomial(20, 1/2) = 2 * 0.41190 = 0.82380
    assert mcnemar_p(11, 9) == pytest.approx(0.823803, abs=1e-6)
    assert mcnemar_p(7, 4) == pytest.approx(2 * (1 + 11 + 55 + 165 + 330) / 2**11)
    assert mcnemar_p(0, 6) == pytest.approx(2 / 64) and mcnemar_p(6, 7) == 1.0 and mcnemar_p(0, 0) == 1.0
    with pytest.raises(ValueError, match="got -1, 2"):
        mcnemar_p(-1, 2)


def test_goal_progress_counts_the_predicates_held_at_the_end_and_the_part_way_failures():
    eps = [
        {**ep("a", "fixed:1", True, 300, episode=0), "goal_final": [True, True]},
        {**ep("a", "fixed:1", False, 1142, episode=1), "goal_final": [True, False]},
        {**ep("a", "fixed:1", False, 1142, episode=2), "goal_final": [False, False]},
        {**ep("a", "fixed:1", False, 1142, episode=3), "goal_final": [False, True]},
    ]
    (row,) = aggregate(eps, ["a"], [1.0], [])
    assert row["goal_progress"] == pytest.approx((1 + 0.5 + 0 + 0.5) / 4)
    assert row["goal_partial"] == pytest.approx(2 / 4)
    table = markdown_table({"results": [row]})
    assert "| a | 1x | 50.0 | 50.0 |" in table
    # episodes that record no goal (a served policy's env, an older log) leave both undefined and the table alone
    (bare,) = aggregate([ep("a", "fixed:1", True, 300)], ["a"], [1.0], [])
    assert bare["goal_progress"] is None and bare["goal_partial"] is None
    assert "Goal progress" not in markdown_table({"results": [bare]})
    # a predicate that held before the first action is no progress: the stove of libero_10 task 8, on from the start
    closed = {**eps[2], "goal_final": [False, False, True], "goal_initial": [False, False, True]}
    (drawer,) = aggregate([closed], ["a"], [1.0], [])
    assert drawer["goal_progress"] == 0.0 and drawer["goal_partial"] == 0.0
    # one-predicate goals never fail part-way: no table either
    (whole,) = aggregate([{**eps[2], "goal_final": [False]}], ["a"], [1.0], [])
    assert whole["goal_progress"] == 0.0 and "Goal progress" not in markdown_table({"results": [whole]})


def test_each_row_says_what_its_policy_read():
    (row,) = aggregate([ep("a", "fixed:1", True, 100, episode=0)], ["a"], [1.0], [])
    row["inputs"] = {
        "cameras": ["agentview_rgb", "eye_in_hand_rgb"],
        "state_keys": ["robot0_eef_pos"],
        "privileged": False,
    }
    assert "| a | 2 cameras + proprio | 1x |" in markdown_table({"results": [row]})
    row["inputs"] = {"cameras": [], "state_keys": ["state"], "privileged": True}
    assert "| a | sim state (privileged) | 1x |" in markdown_table({"results": [row]})
