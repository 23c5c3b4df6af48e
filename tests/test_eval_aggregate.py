import pytest

from tempovla.eval.evaluate import aggregate
from tempovla.eval.report import markdown_table


def ep(policy, cond, success, steps, task=0, gap=0.01, speed=1.0, faults=0):
    return {
        "policy": policy,
        "condition": cond,
        "success": success,
        "steps": steps,
        "suite": "libero_object",
        "task": task,
        "episode": 0,
        "controller_gap_pos": gap,
        "controller_gap_rot": 2 * gap,
        "clipped_fraction": 0.0,
        "mean_speed": speed,
        "error": None,
        "scheduler_errors": 0,
        "scheduler": {"fault_count": faults, "blocked_s": 0.5},
    }


def test_model_ratio_is_steps_at_1x_over_steps_at_s_on_successes():
    eps = [
        ep("a", "fixed:1", True, 150),
        ep("a", "fixed:1", True, 170),
        ep("a", "fixed:1", False, 280),
        ep("a", "fixed:1.5", True, 100),
        ep("a", "fixed:1.5", False, 280),
        ep("a", "phase", True, 120, speed=1.3, faults=2),
    ]
    rows = aggregate(eps, ["a"], [1.0, 1.5], ["phase"], {"a": {1.5: 1.49}})
    one, fast, dyn = rows
    assert one["success_rate"] == pytest.approx(2 / 3) and one["steps"] == 160 and one["model_ratio"] == 1.0
    assert fast["success_rate"] == 0.5 and fast["model_ratio"] == pytest.approx(1.6) and fast["data_ratio"] == 1.49
    assert dyn["speed"] == "dynamic" and dyn["realised_speedup"] == pytest.approx(160 / 120)
    assert dyn["scheduler_faults"] == 2
    assert one["per_suite"]["libero_object"]["episodes"] == 3
    table = markdown_table({"results": rows})
    assert "| a | 1.5x | 50.0 | 2 | 100 | 1.60 (+0.11) | 1.49 |" in table
    assert "realised speed-up 1.33x" in table


def test_no_success_at_1x_leaves_the_ratio_undefined():
    rows = aggregate([ep("a", "fixed:1", False, 280), ep("a", "fixed:2", True, 90)], ["a"], [1.0, 2.0], [])
    assert rows[0]["steps"] is None and rows[1]["model_ratio"] is None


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
    from tempovla.eval.evaluate import EvalConfig, policy_conditions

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
    from tempovla.eval.evaluate import EvalConfig

    assert EvalConfig(first_episode=20).first_episode == 20
    with pytest.raises(ValueError, match="first_episode must be >= 0, got -1"):
        EvalConfig(first_episode=-1)


def test_the_camera_renders_for_image_policies_and_the_vlm_only():
    from tempovla.eval.evaluate import needs_camera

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
