"""The phase split of traced episodes (tempovla.eval.phases): exact labels on a scripted pick-and-place, the
departure rule, the paired report and the command."""

import json

import numpy as np
import pytest

from tempovla.eval.phases import (
    PHASES,
    PhaseRules,
    departure,
    label_phases,
    phase_report,
    phase_runs,
    phase_table,
    step_seconds,
    traced_episodes,
)

OPEN, HELD = 0.08, 0.04  # finger widths (m): open, closed on a 4 cm object


def pick_place(pace: float = 0.01, grip_steps: int = 4) -> tuple[dict, list[str]]:
    """A scripted pick-and-place trace and the phase of each of its steps, built segment by segment.

    The object starts at the origin; the hand comes from 0.4 m away along x at ``pace`` a step, closes its fingers
    over ``grip_steps`` steps, lifts the object 10 cm, carries it 0.3 m along y, sets it down 5 cm and opens.
    """
    hand = [np.array([0.4, 0.0, 0.0])]
    obj = [np.zeros(3)]
    width = [OPEN]
    command: list[float] = []
    expected: list[str] = []

    def step(dh, w, c, label, carried):
        hand.append(hand[-1] + dh)
        obj.append(obj[-1] + dh if carried else obj[-1].copy())
        width.append(w)
        command.append(c)
        expected.append(label)

    while hand[-1][0] - pace > 1e-9:  # in to the object: transit beyond 15 cm, approach within
        step(np.array([-pace, 0, 0]), OPEN, -1.0, "transit" if hand[-1][0] - pace > 0.15 else "approach", False)
    step(-hand[-1] * np.array([1, 0, 0]), OPEN, -1.0, "approach", False)
    for k in range(1, grip_steps + 1):  # the fingers close
        step(np.zeros(3), OPEN - (OPEN - HELD) * k / grip_steps, 1.0, "grasp", False)
    for _ in range(10):  # 10 cm up: lift for the first 4 cm, then carry
        step(np.array([0, 0, 0.01]), HELD, 1.0, "lift" if obj[-1][2] + 0.01 < 0.04 - 1e-9 else "carry", True)
    for _ in range(30):  # 30 cm across
        step(np.array([0, 0.01, 0]), HELD, 1.0, "carry", True)
    for _ in range(5):  # 5 cm down
        step(np.array([0, 0, -0.01]), HELD, 1.0, "place", True)
    for k in range(1, grip_steps + 1):  # the fingers open
        step(np.zeros(3), HELD + (OPEN - HELD) * k / grip_steps, -1.0, "release", False)
    trace = {
        "eef": [h.tolist() for h in hand],
        "width": width,
        "objects": {"cube_pos": [o.tolist() for o in obj]},
        "command": command,
        "gap_pos": [0.001] * len(command),
        "sim_time": [0.05 * i for i in range(len(command) + 1)],
    }
    return trace, expected


def test_label_phases_reads_a_scripted_pick_and_place_exactly():
    trace, expected = pick_place()
    labels = label_phases(trace)
    # the place phase is read off the object's fall over the window: the first step of the descent is seen at once
    assert labels == expected
    assert set(labels) == set(PHASES)


def test_label_phases_without_objects_is_transit_and_bad_lengths_are_named():
    trace, _ = pick_place()
    assert set(label_phases({**trace, "objects": {}})) == {"transit"}
    with pytest.raises(ValueError, match="'width' has"):
        label_phases({**trace, "width": trace["width"][:-1]})


def test_fingers_moving_in_free_space_are_not_contact():
    trace, _ = pick_place()
    trace["width"][3] = 0.06  # a twitch of the fingers 0.37 m from the object
    labels = label_phases(trace)
    assert labels[2] == labels[3] == "transit"


def test_step_seconds_uses_the_simulators_clock():
    trace, _ = pick_place()
    trace["sim_time"] = [0.2 * i for i in range(len(trace["command"]) + 1)]  # four sub-steps a policy step
    assert np.allclose(step_seconds(trace), 0.2)
    del trace["sim_time"]
    assert np.allclose(step_seconds(trace), 0.05)


def test_phase_runs_merge_flickers():
    labels = ["transit"] * 5 + ["approach"] + ["transit"] * 3 + ["approach"] * 4
    assert phase_runs(labels) == [("transit", 5), ("approach", 1), ("transit", 3), ("approach", 4)]
    assert phase_runs(labels, min_run=3) == [("transit", 9), ("approach", 4)]
    assert phase_runs(["grasp"] + ["lift"] * 5, min_run=3) == [("lift", 6)]


def test_departure_is_the_last_shared_phase():
    ref = ["transit"] * 5 + ["approach"] * 5 + ["grasp"] * 4 + ["lift"] * 4 + ["carry"] * 10
    missed = ["transit"] * 5 + ["approach"] * 5 + ["grasp"] * 4 + ["approach"] * 10  # the object slipped
    assert departure(missed, ref) == "grasp"
    assert departure(ref[:12], ref) == "approach"  # ran out of steps approaching (the grasp flicker is merged)
    assert departure(ref, ref) == "carry"
    assert departure(["grasp"] * 5, ref) == "grasp"


def _record(cond, state, success, trace):
    return {
        "policy": "tempo",
        "condition": cond,
        "suite": "libero_object",
        "task": 0,
        "init_state_index": state,
        "success": success,
        "trace": trace,
    }


def test_phase_report_pairs_successes_and_counts_departures():
    slow, _ = pick_place(pace=0.01)
    fast, _ = pick_place(pace=0.02)  # the transit at twice the pace, the rest unchanged
    dropped = {k: (v if not isinstance(v, list) else v[:-10]) for k, v in fast.items()}
    dropped["objects"] = {k: v[:-10] for k, v in fast["objects"].items()}
    episodes = [
        _record("fixed:1", 0, True, slow),
        _record("fixed:1", 1, True, slow),
        _record("fixed:1", 2, False, slow),
        _record("fixed:2", 0, True, fast),
        _record("fixed:2", 1, False, dropped),
        _record("fixed:2", 2, False, fast),
        {**_record("fixed:2", 3, True, None), "trace": None},
    ]
    report = phase_report(episodes)
    two = report["conditions"]["fixed:2"]
    assert two["pairs"] == 1 and two["both_failed"] == 1 and report["untraced"] == 1
    assert two["departures"] == {"carry": 1}  # cut off during the carry
    n_slow = sum(label == "transit" for label in label_phases(slow))
    n_fast = sum(label == "transit" for label in label_phases(fast))
    assert two["time"]["transit"]["seconds"] == pytest.approx(0.05 * n_fast)
    assert two["time"]["transit"]["speedup"] == pytest.approx(n_slow / n_fast)
    assert two["time"]["grasp"]["speedup"] == pytest.approx(1.0)
    assert two["time"]["grasp"]["finger_s"] == pytest.approx(0.05 * 4)
    assert two["time"]["carry"]["gap_mm_per_step"] == pytest.approx(1.0)
    assert report["conditions"]["fixed:1"]["time"]["lift"]["speedup"] == pytest.approx(1.0)
    table = phase_table(report)
    assert "| fixed:2 | 1 |" in table and "carry 1" in table


def test_phase_report_refuses_what_it_cannot_split():
    trace, _ = pick_place()
    with pytest.raises(ValueError, match="no episode of 'tempo' has a trace"):
        phase_report([{**_record("fixed:1", 0, True, None), "trace": None}])
    with pytest.raises(ValueError, match="reference condition 'fixed:1'"):
        phase_report([_record("fixed:2", 0, True, trace)])
    with pytest.raises(ValueError, match="choose one with --policy"):
        phase_report([_record("fixed:1", 0, True, trace), {**_record("fixed:1", 0, True, trace), "policy": "b"}])
    with pytest.raises(ValueError, match="near < far"):
        PhaseRules(near=0.2)


def test_phases_command_reads_the_log_beside_a_results_json(tmp_path, capsys):
    from tempovla.cli import main

    slow, _ = pick_place(pace=0.01)
    fast, _ = pick_place(pace=0.02)
    log = tmp_path / "eval.episodes.jsonl"
    lines = [{"format": "tempovla.eval.episodes"}, _record("fixed:1", 0, True, slow), _record("fixed:2", 0, True, fast)]
    log.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    assert traced_episodes(tmp_path / "eval.json")[1]["condition"] == "fixed:2"
    assert main(["phases", str(tmp_path / "eval.json"), "--json", str(tmp_path / "phases.json")]) == 0
    out = json.loads((tmp_path / "phases.json").read_text())
    assert out["conditions"]["fixed:2"]["pairs"] == 1
    assert "transit" in capsys.readouterr().out
    assert main(["phases", str(tmp_path / "none.json")]) != 0


def test_phases_command_reads_several_logs_together(tmp_path):
    from tempovla.cli import main

    slow, _ = pick_place(pace=0.01)
    fast, _ = pick_place(pace=0.02)
    header = json.dumps({"format": "tempovla.eval.episodes"})
    (tmp_path / "one.episodes.jsonl").write_text(header + "\n" + json.dumps(_record("fixed:1", 0, True, slow)) + "\n")
    (tmp_path / "two.episodes.jsonl").write_text(header + "\n" + json.dumps(_record("fixed:2", 0, True, fast)) + "\n")
    both = f"{tmp_path / 'one.json'},{tmp_path / 'two.episodes.jsonl'}"
    assert main(["phases", both, "--json", str(tmp_path / "phases.json")]) == 0
    assert json.loads((tmp_path / "phases.json").read_text())["conditions"]["fixed:2"]["pairs"] == 1
    with pytest.raises(ValueError, match=r"is in both .*one\.episodes\.jsonl and .*one\.episodes\.jsonl"):
        traced_episodes(tmp_path / "one.json", tmp_path / "one.episodes.jsonl")
