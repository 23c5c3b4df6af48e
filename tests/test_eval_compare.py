"""``tempovla compare`` (tempovla.eval.compare): arms (policy at a condition), the paired difference and the paired
speed ratio."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from tempovla.eval import compare as pc
from test_eval_aggregate import ep


def run_command(*args: str) -> str:
    """The printed lines of ``tempovla compare ARGS``, run as a user would."""
    cmd = [sys.executable, "-m", "tempovla.cli", "compare", *args]
    return subprocess.run(cmd, capture_output=True, text=True, check=True).stdout


def results(tmp_path: Path) -> Path:
    """tempo at 1x: episodes 0-3 succeed in 200 steps, 4 fails; phase: 0-2 in 150 steps, 3 fails, 4 in 300."""
    eps = [ep("tempo", "fixed:1", i < 4, 200 if i < 4 else 455, episode=i) for i in range(5)]
    eps += [ep("tempo", "phase", i != 3, 150 if i < 3 else 300, episode=i) for i in range(5)]
    eps += [ep("base", "fixed:1", i < 2, 250, episode=i) for i in range(5)]
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"per_episode": eps}))
    return path


def test_an_arm_is_a_policy_at_a_condition(tmp_path):
    path = results(tmp_path)
    assert pc.split_arm(f"{path}:tempo@phase", "fixed:1") == ([str(path)], "tempo", "phase")
    assert pc.split_arm("a.json,b.json:tempo", "fixed:1.5") == (["a.json", "b.json"], "tempo", "fixed:1.5")
    with pytest.raises(ValueError, match="bad arm 'tempo'"):
        pc.split_arm("tempo", "fixed:1")
    with pytest.raises(ValueError, match="no episodes of policy 'tempo' at condition 'fixed:2'"):
        pc.episodes(f"{path}:tempo@fixed:2")


def test_scheduler_against_1x_of_the_same_policy(tmp_path):
    path = results(tmp_path)
    r = pc.compare(pc.episodes(f"{path}:tempo@fixed:1"), pc.episodes(f"{path}:tempo@phase"))
    # pairs both succeed: 0, 1, 2 -> 600 steps at 1x over 450 under phase
    assert (r["pairs"], r["success_a"], r["success_b"], r["only_a"], r["only_b"]) == (5, 4, 4, 1, 1)
    assert r["speed_ratio_b"] == pytest.approx(600 / 450) and r["both_succeed"] == 3
    d, lo, hi = r["difference"]
    half = 1.959963984540054 * math.sqrt(2) / 5  # (1 + 1 - 0) / 25 under the root
    assert d == 0 and lo == pytest.approx(-half) and hi == pytest.approx(half)
    assert r["p"] == 1.0
    within = pc.compare(pc.episodes(f"{path}:tempo@fixed:1"), pc.episodes(f"{path}:tempo@phase"), limit=250)
    assert (within["success_b"], within["only_a"], within["only_b"]) == (3, 1, 0)  # episode 4's 300 steps drop out


def test_two_policies_and_the_printed_line(tmp_path):
    path = results(tmp_path)
    r = pc.compare(pc.episodes(f"{path}:tempo"), pc.episodes(f"{path}:base"))
    assert (r["only_a"], r["only_b"]) == (2, 0)
    d, lo, _ = r["difference"]
    assert d == pytest.approx(0.4) and lo == pytest.approx(0.4 - 1.959963984540054 * math.sqrt(2 - 4 / 5) / 5)
    out = run_command(f"{path}:tempo@fixed:1", f"{path}:tempo@phase", "--within", "250")
    assert "5 paired episodes" in out and "B's speed vs A 1.33 (3 pairs)" in out
    assert "within 250 steps: A 80%" in out and "B 60%" in out


def test_replicates_pool_pair_by_pair_and_keep_their_own_episodes(tmp_path):
    # seed 0's file: tempo 4 of 5, base 2 of 5 (results); seed 1's: tempo0 fails episode 0, base0 wins it
    first = results(tmp_path)
    eps = [ep("tempo", "fixed:1", i != 0, 200, episode=i) for i in range(5)]
    eps += [ep("base", "fixed:1", i == 0, 250, episode=i) for i in range(5)]
    second = tmp_path / "s1.json"
    second.write_text(json.dumps({"per_episode": eps}))
    a = pc.episodes(f"{first}:tempo+{second}:tempo")
    b = pc.episodes(f"{first}:base+{second}:base")
    assert len(a) == len(b) == 10 and (1, "libero_object", 0, 0) in a  # the same episode twice, once per replicate
    r = pc.compare(a, b)
    # seed 0: only tempo 2 (episodes 2, 3), seed 1: only tempo 4 (1-4), only base 1 (0)
    assert (r["pairs"], r["success_a"], r["success_b"], r["only_a"], r["only_b"]) == (10, 8, 3, 6, 1)
    with pytest.raises(ValueError, match="no episodes of policy 'tempo' at condition 'fixed:2'"):
        pc.episodes(f"{first}:tempo+{second}:tempo", "fixed:2")  # the default condition reaches every part


def test_one_episode_in_two_files_of_one_arm_is_refused_by_name(tmp_path):
    first = results(tmp_path)
    second = tmp_path / "again.json"
    second.write_text(first.read_text())
    with pytest.raises(ValueError, match=r"episode \('libero_object', 0, 0\) is in both .*r.json and .*again.json"):
        pc.episodes(f"{first},{second}:tempo")
    third = tmp_path / "more.json"  # other episodes of the same policy pool as before
    third.write_text(json.dumps({"per_episode": [ep("tempo", "fixed:1", True, 200, episode=i) for i in (5, 6)]}))
    assert len(pc.episodes(f"{first},{third}:tempo")) == 7


def test_every_condition_pairs_condition_by_condition(tmp_path):
    path = results(tmp_path)
    every = pc.episodes(f"{path}:tempo@*")
    assert len(every) == 10 and ("phase", "libero_object", 0, 3) in every
    # base has only fixed:1: its five episodes pair with tempo's fixed:1 ones, tempo's phase episodes have no partner
    r = pc.compare(every, pc.episodes(f"{path}:base@*"))
    assert (r["pairs"], r["only_a"], r["only_b"]) == (5, 2, 0)
    out = run_command(f"{path}:tempo", f"{path}:tempo", "--condition", "*")
    # an arm against itself over both conditions: ten pairs, 8 successes each, no discordant pair
    assert "10 paired episodes" in out and "A 80%" in out and "only A 0, only B 0" in out


def test_a_condition_pattern_takes_the_conditions_it_matches(tmp_path):
    path = results(tmp_path)
    fixed = pc.episodes(f"{path}:tempo@fixed:*")
    # tempo's five fixed:1 episodes, not its phase row
    assert sorted(fixed) == [("fixed:1", "libero_object", 0, i) for i in range(5)]
    assert len(pc.episodes(f"{path}:tempo@*")) == 10
    with pytest.raises(ValueError, match="at condition 'fixed:2\\*'"):
        pc.episodes(f"{path}:tempo@fixed:2*")


def test_the_command_prints_each_budget_and_refuses_arms_without_common_episodes(tmp_path):
    path = results(tmp_path)
    assert pc.run(f"{path}:tempo@fixed:1", f"{path}:tempo@phase", within="250,400")[1:] == [
        "              as run: A 80% [38, 96]  B 80% [38, 96]  A - B +0 [-55, +55]  only A 1, only B 1, exact McNemar "
        "p = 1.000  B's speed vs A 1.33 (3 pairs)",
        "    within 250 steps: A 80% [38, 96]  B 60% [23, 88]  A - B +20 [-15, +55]  only A 1, only B 0, exact "
        "McNemar p = 1.000  B's speed vs A 1.33 (3 pairs)",
        "    within 400 steps: A 80% [38, 96]  B 80% [38, 96]  A - B +0 [-55, +55]  only A 1, only B 1, exact McNemar "
        "p = 1.000  B's speed vs A 1.33 (3 pairs)",
    ]
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"per_episode": [ep("base", "fixed:1", True, 250, task=3)]}))
    with pytest.raises(ValueError, match="no common episodes of"):
        pc.run(f"{path}:tempo", f"{other}:base")
    # through the command: one line naming the problem, exit status 2, no traceback
    bad = subprocess.run(
        [sys.executable, "-m", "tempovla.cli", "compare", f"{path}:tempo", f"{other}:base"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and bad.stderr.startswith("tempovla compare: error: no common episodes of")
    assert "Traceback" not in bad.stderr
