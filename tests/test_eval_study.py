"""``tempovla study`` (tempovla.eval.study) across suites: the paper-layout table from per-suite results JSONs (no
simulator)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tempovla.eval import study
from tempovla.eval.metrics import aggregate
from test_eval_aggregate import ep


def write(out: Path, suite: str, name: str, wins_1x: int, steps_1x: int, steps_fast: int, ratio: float) -> None:
    eps = [ep(name, "fixed:1", i < wins_1x, steps_1x, episode=i, budget=280) for i in range(4)]
    eps += [ep(name, "fixed:1.5", True, steps_fast, episode=i, budget=280) for i in range(4)]
    for e in eps:
        e["suite"] = suite
    rows = aggregate(eps, [name], [1.0, 1.5], [], {name: {1.0: 1.0, 1.5: ratio}})
    path = out / suite / "table2" / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"results": rows}))


def test_a_block_across_suites_has_a_column_per_suite_and_the_averages(tmp_path):
    write(tmp_path, "libero_spatial", "text", wins_1x=4, steps_1x=150, steps_fast=100, ratio=1.46)
    write(tmp_path, "libero_object", "text", wins_1x=2, steps_1x=250, steps_fast=200, ratio=1.50)
    table = study.suites_table(tmp_path, ["libero_spatial", "libero_object"], "table2").splitlines()
    assert table[0] == (
        "| policy | speed | libero_spatial | libero_object | Avg. | Steps | paired Model Ratio (pairs) | Data Ratio |"
    )
    # 1x: 4/4 and 2/4 (Wilson [51, 100] and [15, 85]), average 75.0, steps (150 + 250) / 2
    assert table[2] == "| text | 1x | 100 [51, 100] | 50 [15, 85] | 75.0 | 200 | 1.00 (6) | 1.00 |"
    # 1.5x: paired ratios 1.5 (4 pairs) and 1.25 (2 pairs), data ratios 1.46 and 1.50
    assert table[3] == "|  | 1.5x | 100 [51, 100] | 100 [51, 100] | 100.0 | 150 | 1.38 (6) | 1.48 |"
    # policies of the block without results are left out; a suite without a policy's results shows "-"
    assert len(table) == 4
    write(tmp_path, "libero_spatial", "modulation", wins_1x=1, steps_1x=150, steps_fast=100, ratio=1.4)
    rows = study.suites_table(tmp_path, ["libero_spatial", "libero_object"], "table2").splitlines()
    assert rows[4] == "| modulation | 1x | 25 [5, 70] | - | 25.0 | 150 | 1.00 (1) | 1.00 |"


def test_every_suite_trains_on_the_goal_state_unless_told_otherwise():
    assert [study.state_keys_for(s, "auto") for s in study.SUITES] == ["goal"] * 4
    assert study.state_keys_for("libero_10", "flat") is None
    assert study.state_keys_for("libero_object", "goal") == "goal"
    assert study.state_keys_for("libero_object", "ee_pos,gripper_states") == "ee_pos,gripper_states"


def test_a_policy_folder_trained_on_another_state_is_refused_before_anything_runs(tmp_path):
    import argparse

    out = tmp_path / "libero_10"
    run = out / "table2" / "text"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"train": {"data": str(out / "data_libero_10"), "state_keys": []}}))
    args = argparse.Namespace(
        demos=2,
        tasks="0",
        parallel=1,
        seed=0,
        data_seed=None,
        max_attempts=None,
        state_keys="auto",
        policies="text",
        blocks="table2",
    )
    with pytest.raises(ValueError, match="trained on state keys flat, not goal"):
        study.run_suite(args, "libero_10", ["table2"], out)
    assert not (out / "logs").exists()  # refused before generating


def test_a_resumed_suites_stage_times_add_up_with_each_runs_core_hours(tmp_path):
    path = tmp_path / "stage_times.json"
    first = study.add_stage_times(path, {"generate_s": 600.0, "train_s": 1200.0, "eval_s": 1800.0}, parallel=2)
    assert first == {"generate_s": 600.0, "train_s": 1200.0, "eval_s": 1800.0, "core_s": 7200.0, "runs": 1}
    # resumed with one process: the eval finishes in 900 s, the other stages find their work done
    total = study.add_stage_times(path, {"generate_s": 2.0, "train_s": 0.0, "eval_s": 900.0}, parallel=1)
    assert total == {"generate_s": 602.0, "train_s": 1200.0, "eval_s": 2700.0, "core_s": 8102.0, "runs": 2}
    assert json.loads(path.read_text()) == total
    assert study.stage_times(total) == (
        "Wall time 4502 s (generate 602 s, train 1200 s, eval 2700 s) over 2 run(s) of this study; "
        "at most 2.25 core-hours (each run's wall time x its --parallel)."
    )


def test_the_suites_timing_table_has_a_core_hours_column(tmp_path):
    write(tmp_path, "libero_spatial", "text", wins_1x=4, steps_1x=150, steps_fast=100, ratio=1.46)
    write(tmp_path, "libero_object", "text", wins_1x=2, steps_1x=250, steps_fast=200, ratio=1.50)
    timings = {
        "libero_spatial": {"generate_s": 60.0, "train_s": 120.0, "eval_s": 180.0, "core_s": 1080.0, "runs": 1},
        "libero_object": {"generate_s": 0.0, "train_s": 0.0, "eval_s": 1800.0, "core_s": 5400.0, "runs": 2},
    }
    study.write_suites_tables(tmp_path, ["libero_spatial", "libero_object"], ["table2"], timings, "study.py")
    text = (tmp_path / "STUDY.md").read_text().splitlines()
    assert "| libero_spatial | 60 | 120 | 180 | 6.0 | 0.30 |" in text
    assert "| libero_object | 0 | 0 | 1800 | 30.0 | 1.50 |" in text
    assert json.loads((tmp_path / "study_timings.json").read_text()) == timings


def test_the_speed_curves_per_suite_hold_each_rows_interval_and_paired_ratio(tmp_path):
    write(tmp_path, "libero_spatial", "text", wins_1x=4, steps_1x=150, steps_fast=100, ratio=1.46)
    write(tmp_path, "libero_object", "text", wins_1x=2, steps_1x=250, steps_fast=200, ratio=1.50)
    curves = study.speed_curves(tmp_path, ["libero_spatial", "libero_object", "libero_goal"], "table2")
    assert list(curves) == ["text"]  # the block's other policies have no results
    assert list(curves["text"]) == ["libero_spatial", "libero_object"]  # libero_goal has none either
    (s1, sr1, lo1, hi1, mr1), (s15, sr15, *_, mr15) = curves["text"]["libero_object"]
    assert (s1, sr1, mr1) == (1.0, 50.0, None)  # 1x: its 2 successes are its 2 pairs, under MIN_PLOT_PAIRS
    assert (round(lo1), round(hi1)) == (15, 85)  # Wilson, 2 of 4
    assert (s15, sr15) == (1.5, 100.0)
    assert mr15 is None  # 2 pairs (the states that succeed at both), under MIN_PLOT_PAIRS: not drawn
    (_, _, _, _, mr1), (_, _, _, _, mr15) = curves["text"]["libero_spatial"]
    assert (mr1, study.MIN_PLOT_PAIRS) == (1.0, 3)
    assert mr15 == pytest.approx(150 / 100)  # 4 pairs: 1x steps over 1.5x steps on the states that succeed at both


def test_the_suites_study_draws_a_figure_per_block_and_links_it(tmp_path):
    pytest.importorskip("matplotlib")
    write(tmp_path, "libero_spatial", "text", wins_1x=4, steps_1x=150, steps_fast=100, ratio=1.46)
    timings = {"libero_spatial": {"generate_s": 1.0, "train_s": 1.0, "eval_s": 1.0, "core_s": 3.0, "runs": 1}}
    study.write_suites_tables(tmp_path, ["libero_spatial"], ["table2", "table6"], timings, "study.py")
    assert (tmp_path / "table2.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (tmp_path / "table6.png").exists()  # no results for it: no empty figure
    text = (tmp_path / "STUDY.md").read_text()
    assert "![table2: success and paired Model Ratio per suite](table2.png)" in text
    assert "table6.png" not in text


def test_a_second_training_seed_keeps_the_first_studys_demos(tmp_path):
    import argparse

    args = argparse.Namespace(demos=20, tasks="0,1", parallel=2, seed=1, data_seed=0, max_attempts=None)
    gen = study.generate_command(args, "libero_goal", tmp_path / "data_libero_goal")
    assert gen[gen.index("--seed") + 1] == "0"  # the data of seed 0, so generate resumes the linked files
    args.data_seed = None
    gen = study.generate_command(args, "libero_goal", tmp_path / "data_libero_goal")
    assert gen[gen.index("--seed") + 1] == "1"
    assert "--max-attempts" not in gen
    args.max_attempts = 40
    assert study.generate_command(args, "libero_goal", tmp_path)[-2:] == ["--max-attempts", "40"]


def test_per_process_times_add_up_per_block_over_resumed_runs_and_suites(tmp_path):
    path = tmp_path / "libero_spatial" / "job_times.json"
    path.parent.mkdir()
    first = {"train table2/text": (600.0, 1), "train table6/wide": (900.0, 1), "eval table2/text": (300.0, 2)}
    study.add_job_times(path, first)
    # resumed: the eval's second part ran alone on 2 workers, a cotune eval under another controller preset
    total = study.add_job_times(path, {"eval table2/text": (150.0, 2), "eval cotune/to_3x_wide": (360.0, 2)})
    assert total["eval table2/text"] == {"s": 450.0, "core_s": 900.0}
    assert total["train table6/wide"] == {"s": 900.0, "core_s": 900.0}
    assert json.loads(path.read_text()) == total
    assert study.block_core_s(total, "table2") == {"train": 600.0, "eval": 900.0}
    assert study.block_core_s(total, "cotune") == {"train": 0.0, "eval": 720.0}
    assert study.block_times_line(total, ["table2", "table6"]) == (
        "Core-hours per block, from each process's own wall time x its cores: table2 0.17 (train) + 0.25 (eval); "
        "table6 0.25 (train) + 0.00 (eval)."
    )
    # a second suite with the same block; a third without per-process times (a study from before they were kept)
    other = tmp_path / "libero_object" / "job_times.json"
    other.parent.mkdir()
    study.add_job_times(other, {"train table2/text": (1200.0, 1), "eval table2/text": (600.0, 2)})
    table = study.block_table(tmp_path, ["libero_spatial", "libero_object", "libero_goal"], ["table2"], 2)
    lines = table.splitlines()
    assert lines[0] == "| block | train (core-h) | eval (core-h) | core-hours | minutes on 2 cores |"
    # train 600 + 1200 s, eval 900 + 1200 core-s: 3900 core-s, 1.08 core-hours, 32.5 minutes on 2 cores
    assert lines[2] == "| table2 | 0.50 | 0.58 | 1.08 | 32.5 |"
    assert "No per-process times for libero_goal" in lines[-1]


def write_episodes(out: Path, suite: str, name: str, wins_1x: int, steps_fast: int) -> None:
    """A study's eval of one policy with its episodes: 4 states at 1x (the first wins_1x succeed in 200 steps) and
    at 1.5x (all succeed in steps_fast)."""
    eps = [ep(name, "fixed:1", i < wins_1x, 200, episode=i, budget=280) for i in range(4)]
    eps += [ep(name, "fixed:1.5", True, steps_fast, episode=i, budget=280) for i in range(4)]
    for e in eps:
        e["suite"] = suite
    rows = aggregate(eps, [name], [1.0, 1.5], [], {name: {1.0: 1.0, 1.5: 1.5}})
    path = out / suite / "table2" / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"results": rows, "per_episode": eps}))


def test_two_training_seeds_pool_their_episodes_and_pair_only_within_a_seed(tmp_path):
    seed0, seed1 = tmp_path / "s0", tmp_path / "s1"
    write_episodes(seed0, "libero_spatial", "text", wins_1x=4, steps_fast=100)
    write_episodes(seed1, "libero_spatial", "text", wins_1x=2, steps_fast=160)
    rows = {r["condition"]: r for r in study.suite_results([seed0, seed1], "libero_spatial", "table2", "text")}
    assert (rows["fixed:1"]["successes"], rows["fixed:1"]["episodes"]) == (6, 8)
    # pairs within a seed: 4 of seed 0 (200 vs 100 steps) and 2 of seed 1 (200 vs 160): 2400 / 720 steps
    assert rows["fixed:1.5"]["n_pairs"] == 6
    assert rows["fixed:1.5"]["model_ratio_paired"] == pytest.approx((6 * 200) / (4 * 100 + 2 * 160))
    assert rows["fixed:1.5"]["data_ratio"] == 1.5
    table = study.suites_table([seed0, seed1], ["libero_spatial"], "table2").splitlines()
    assert table[2] == "| text | 1x | 75 [41, 93] | 75.0 | 200 | 1.00 (6) | 1.00 |"  # 6 of 8, Wilson
    # a study without that eval yet: nothing pooled, the cell shows "-" rather than one seed's figure as both
    assert study.suite_results([seed0, tmp_path / "s2"], "libero_spatial", "table2", "text") is None
    study.write_pooled_tables([seed0, seed1], ["libero_spatial"], ["table2"], "study.py --pool s1")
    text = (seed0 / "STUDY_pooled.md").read_text()
    assert "| text | 1x | 75 [41, 93] |" in text and "pooled over" in text


def test_the_block_table_command_lays_out_each_policys_rows(tmp_path):
    write(tmp_path, "libero_spatial", "text", wins_1x=4, steps_1x=150, steps_fast=100, ratio=1.46)
    write(tmp_path, "libero_spatial", "modulation", wins_1x=1, steps_1x=150, steps_fast=100, ratio=1.4)
    folder = tmp_path / "libero_spatial" / "table2"
    lines = study.folder_table(folder, ["text", "modulation"]).splitlines()
    assert lines[0] == (
        "| policy | speed | success (%) [95% CI] | steps | Model Ratio | paired (pairs) | Data Ratio | budget |"
    )
    assert lines[2] == "| text | 1x | 100 [51, 100] | 150 | 1.00 | 1.00 (4) | 1.00 | 280 |"
    assert lines[4].startswith("| modulation | 1x | 25 [5, 70] | 150 |")
    out = subprocess.run(
        [sys.executable, "-m", "tempovla.cli", "study", "table", str(folder)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert out == study.folder_table(folder) + "\n"  # every results JSON, sorted: modulation first
    assert out.splitlines()[2].startswith("| modulation | 1x |")


def test_an_unknown_block_or_suite_is_one_line_before_anything_runs(tmp_path):
    for args, text in (
        (["--blocks", "table9"], "unknown block 'table9'; expected one of table2, table3, table6, cotune"),
        (["--suite", "libero_100"], "unknown suite 'libero_100'"),
    ):
        cmd = [sys.executable, "-m", "tempovla.cli", "study", "run", *args, "--out", str(tmp_path / "s")]
        bad = subprocess.run(cmd, capture_output=True, text=True)
        assert bad.returncode == 2 and bad.stderr.startswith(f"tempovla study: error: {text}"), bad.stderr
    assert not (tmp_path / "s").exists()


def test_a_block_at_0_and_100_percent_plots(tmp_path):
    pytest.importorskip("matplotlib")
    # 0 of 3 and 10 of 10: Wilson bounds a hair past the point, which made matplotlib refuse the error bars
    eps = [ep("text", "fixed:1", False, 300, episode=i, budget=280) for i in range(3)]
    eps += [ep("text", "fixed:1.5", True, 200, episode=i, budget=280) for i in range(10)]
    for e in eps:
        e["suite"] = "libero_spatial"
    path = tmp_path / "libero_spatial" / "table2" / "text.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"results": aggregate(eps, ["text"], [1.0, 1.5], [])}))
    figure = study.plot_suites(tmp_path, ["libero_spatial"], "table2")
    assert figure == tmp_path / "table2.png" and figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_study_policys_train_and_eval_commands(tmp_path):
    import argparse

    args = argparse.Namespace(
        preset="small", steps=2000, seed=1, tasks="0,1", episodes=10, controller="default", backend="process",
        ray_address=None, phase=True,
    )  # fmt: skip
    run = tmp_path / "table2" / "text"
    run.mkdir(parents=True)  # killed before its first checkpoint: removed, trained afresh
    cmd = study.train_command(args, tmp_path / "data", run, "0.75,1,1.25", "text", "goal")
    assert cmd[:8] == [
        "train",
        "--preset",
        "small",
        "--data",
        str(tmp_path / "data"),
        "--speeds",
        "0.75,1,1.25",
        "--conditioning",
    ]
    assert cmd[-2:] == ["--out", str(run)] and ["--state-keys", "goal"] == cmd[-4:-2] and not run.exists()
    (run / "checkpoints" / "step_001000").mkdir(parents=True)
    assert study.train_command(args, tmp_path / "data", run, "1", "text", "")[-2:] == ["--resume", str(run)]
    cmd = study.eval_command(args, "libero_10", f"text={run}", "1,1.5", tmp_path / "text.json", 2, 330)
    assert cmd[cmd.index("--workers") + 1] == "2" and cmd[-4:] == ["--scheduler", "phase", "--max-steps", "330"]
    assert "--resume" in cmd and "--ray-address" not in cmd and cmd[cmd.index("--tasks") + 1] == "0,1"
