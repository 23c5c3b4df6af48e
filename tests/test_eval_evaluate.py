"""``evaluate()`` on the real simulator with a real (tiny, briefly trained) policy: the protocol, held-out checks,
kill-and-resume, and the Ray backend against the process backend, episode by episode."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("libero.libero", reason="needs the sim extra: pip install -e '.[sim]'")
pytest.importorskip("torch", reason="needs the policy extra: pip install -e '.[policy]'")

from tempovla.eval.evaluate import EvalConfig, evaluate
from tempovla.eval.held_out import check_held_out, seen_states, training_facts

pytestmark = [pytest.mark.sim, pytest.mark.policy]

#: What may differ between two runs of the same episode: wall-clock timings.
TIMING = ("wall_s", "policy_s", "scheduler_s", "run")
TINY_MODEL = dict(d_model=32, num_heads=4, prefix_layers=1, expert_layers=1, mod_hidden=16, max_text_tokens=16)


def comparable(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records]


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two expert demos of libero_object task 0 from fresh placements (the default)."""
    from tempovla.expert.generate import GenerateConfig, generate

    out = tmp_path_factory.mktemp("eval_data")
    generate(GenerateConfig("libero_object", 2, str(out), tasks=(0,), seed=7, max_attempts=6), show_progress=False)
    return out


@pytest.fixture(scope="module")
def run(data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real speed-conditioned policy trained for 3 steps on those demos (the plumbing is tested, not skill)."""
    from tempovla.policy.config import ModelConfig, TrainConfig
    from tempovla.policy.train import train

    root = tmp_path_factory.mktemp("eval_run")
    cfg = TrainConfig(data=str(data), speeds=(0.5, 1.0, 1.5), steps=3, batch_size=8, warmup_steps=1, log_every=1)
    train(cfg, ModelConfig(**TINY_MODEL), root / "run", progress=False)
    return root / "run"


CONFIG = EvalConfig(
    suite="libero_object",
    speeds=(0.5, 1.0),
    schedulers=("phase",),
    episodes_per_task=2,
    first_episode=3,
    tasks=(0,),
    max_steps=15,
)


@pytest.fixture(scope="module")
def process_results(run: Path) -> dict:
    return evaluate({"tempo": str(run)}, CONFIG, progress=False)


def test_the_protocol_is_followed_and_recorded(process_results: dict) -> None:
    res = process_results
    assert res["format"] == "tempovla.eval" and res["version"] == 2
    assert res["protocol"]["settle_steps"] == 10 and res["protocol"]["budgets"] == {
        "fixed:0.5": 30,
        "fixed:1": 15,
        "phase": 15,
    }
    eps = res["per_episode"]
    assert len(eps) == 6 and {e["init_state_index"] for e in eps} == {3, 4}
    for e in eps:
        # the settle steps are not counted: an untrained policy fails and spends exactly its budget
        assert e["steps"] == e["budget"] == CONFIG.budget(e["condition"])
        assert e["seen_in_training"] is False and e["seed"] == 0 and e["error"] is None
    rows = {r["condition"]: r for r in res["results"]}
    assert set(rows) == {"fixed:0.5", "fixed:1", "phase"}
    assert rows["phase"]["budget"] == rows["fixed:1"]["budget"] == 15 and rows["fixed:0.5"]["budget"] == 30
    assert all(r["train_eval_overlap"] == 0 and r["success_ci"][0] <= r["success_rate"] for r in rows.values())
    assert res["config"]["checkpoints"]["tempo"].startswith("step_000003:")


def test_two_worker_processes_give_the_same_episodes(run: Path, process_results: dict) -> None:
    from dataclasses import replace

    two = evaluate({"tempo": str(run)}, replace(CONFIG, workers=2), progress=False)
    assert comparable(two["per_episode"]) == comparable(process_results["per_episode"])


def test_the_ray_backend_gives_the_same_episodes_as_the_process_backend(run: Path, process_results: dict) -> None:
    pytest.importorskip("ray", reason="needs the ray extra: pip install -e '.[ray]'")
    from dataclasses import replace

    res = evaluate({"tempo": str(run)}, replace(CONFIG, backend="ray", workers=2), progress=False)
    assert comparable(res["per_episode"]) == comparable(process_results["per_episode"])
    assert res["results"] == process_results["results"] or [
        {k: v for k, v in r.items() if k != "scheduler_blocked_s"} for r in res["results"]
    ] == [{k: v for k, v in r.items() if k != "scheduler_blocked_s"} for r in process_results["results"]]


def test_episodes_from_the_training_states_are_flagged(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Data recorded from the fixed states (--init-states fixed) overlaps the evaluation: found by comparing states."""
    from tempovla.expert.generate import GenerateConfig, generate
    from tempovla.sim.env import init_states

    generate(
        GenerateConfig("libero_object", 1, str(tmp_path / "fixed"), tasks=(0,), init_states="fixed", max_attempts=3),
        show_progress=False,
    )
    run = tmp_path / "run"
    run.mkdir()
    _fake_run(run, tmp_path / "fixed")  # a run without data_facts.json (trained before it was recorded)
    starts = training_facts(run, (1.0,))["start_states"]
    assert capsys.readouterr().err.startswith(f"warning: {run} records no training-data facts")
    fixed = init_states("libero_object", 0)
    seen = seen_states(starts, "libero_object", 0, fixed)
    # the one kept demo started from one fixed state (attempt a uses state a mod 50), and from no other
    assert seen.sum() == 1 and seen[: seen.argmax() + 1].sum() == 1
    assert not seen_states(starts, "libero_object", 1, init_states("libero_object", 1)).any()  # another task
    # evaluating on that state is warned about before the sweep runs, and an evaluation beside it is not
    index = int(seen.argmax())
    cfg = EvalConfig(suite="libero_object", speeds=(1.0,), tasks=(0,), first_episode=index, episodes_per_task=2)
    flags = check_held_out({"leaky": str(run)}, cfg, (0,), {"leaky": starts})
    assert flags["leaky"][0][index] and capsys.readouterr().err.strip() == (
        f"warning: 1 of the evaluated initial states of 'leaky' are states its training demonstrations started "
        f"from (task 0 state {index}): those episodes are not held out"
    )
    beside = EvalConfig(speeds=(1.0,), tasks=(0,), first_episode=index + 1)
    check_held_out({"leaky": str(run)}, beside, (0,), {"leaky": starts})
    assert capsys.readouterr().err == ""


def test_the_evaluation_reads_the_training_facts_from_the_run_not_the_data(
    run: Path, data: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """The run's data_facts.json holds what re-reading its data gave: evaluation no longer needs that data."""
    import shutil

    from tempovla.data import read_episodes
    from tempovla.policy.data_facts import data_ratios, start_states

    moved = tmp_path / "moved"
    shutil.copytree(run, moved)
    cfg = json.loads((moved / "config.json").read_text())
    cfg["train"]["data"] = str(tmp_path / "gone")  # the data is not here any more
    (moved / "config.json").write_text(json.dumps(cfg))
    facts = training_facts(moved, (0.5, 1.0))
    assert capsys.readouterr().err == ""  # no fallback warning: nothing was re-read
    eps = read_episodes(data, load_obs=False)
    expected = start_states(eps)
    assert facts["start_states"].keys() == expected.keys()
    for key, states in expected.items():
        np.testing.assert_array_equal(facts["start_states"][key], states)
    # the run's seed (0) and training speeds; a speed it did not train at has no Data Ratio
    ratios = data_ratios([e.actions for e in eps], "libero", (0.5, 1.0, 1.5), mode="exact", seed=0)
    assert facts["data_ratio"] == ratios and facts["data_ratio"].get(0.75) is None


def test_sampled_placements_are_fresh_and_reproducible(data: Path) -> None:
    from tempovla.data import read_episodes
    from tempovla.sim.env import init_states

    eps = read_episodes(data, load_obs=False)
    starts = np.stack([np.asarray(e.attrs["init_state"]) for e in eps])
    fixed = init_states("libero_object", 0)
    assert [e.attrs["init_source"] for e in eps] == ["sampled", "sampled"]
    assert np.abs(starts[:, None, :] - fixed[None]).max(axis=2).min() > 1e-3  # far from every fixed state
    assert np.abs(starts[0] - starts[1]).max() > 1e-3  # and from each other
    assert all(e.attrs["settle_steps"] == 10 for e in eps)
    # states[0] is after the settle: the objects have moved (dropped onto the table) since the sampled state
    assert all(not np.array_equal(e.states[0], np.asarray(e.attrs["init_state"])) for e in eps)


def _fake_run(run: Path, data: Path) -> None:
    from tempovla.policy.config import CHECKPOINT_VERSION, ModelConfig, TrainConfig
    from tempovla.policy.train import FORMAT

    cfg = {
        "format": FORMAT,
        "version": CHECKPOINT_VERSION,
        "model": ModelConfig(state_dim=4).to_dict(),
        "train": TrainConfig(data=str(data), speeds=(1.0,)).to_dict(),
    }
    (run / "config.json").write_text(json.dumps(cfg))


# ---------------------------------------------------------------------------------------------------- kill + resume
def _eval_cmd(run: Path, out: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "tempovla.cli",
        "eval",
        "--run",
        f"tempo={run}",
        "--suite",
        "libero_object",
        "--tasks",
        "0",
        "--speeds",
        "1,1.5",
        "--episodes-per-task",
        "4",
        "--max-steps",
        "12",
        "--json",
        str(out),
        *extra,
    ]


def _records(log: Path) -> list[dict]:
    lines = log.read_text().splitlines()[1:]
    out = []
    for line in lines:
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass  # the line the kill tore
    return out


def test_a_killed_sweep_resumes_to_the_uninterrupted_results(run: Path, tmp_path: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    straight = tmp_path / "straight.json"
    subprocess.run(_eval_cmd(run, straight), check=True, capture_output=True, env=env)

    broken = tmp_path / "broken.json"
    log = tmp_path / "broken.episodes.jsonl"
    proc = subprocess.Popen(_eval_cmd(run, broken), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    deadline = time.time() + 300
    while time.time() < deadline and (not log.is_file() or len(_records(log)) < 3):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = len(_records(log))
    assert 3 <= finished < 8 and not broken.exists(), "the kill must land mid-sweep"

    resumed = subprocess.run(_eval_cmd(run, broken, "--resume"), check=True, capture_output=True, env=env, text=True)
    a, b = json.loads(straight.read_text()), json.loads(broken.read_text())
    assert comparable(a["per_episode"]) == comparable(b["per_episode"]) and len(a["per_episode"]) == 8
    assert [r["success_rate"] for r in a["results"]] == [r["success_rate"] for r in b["results"]]
    # the resumed process ran only the missing episodes: the log holds each episode once
    keys = [(r["condition"], r["episode"]) for r in _records(log)]
    assert len(keys) == len(set(keys)) == 8, resumed.stderr

    other = subprocess.run(_eval_cmd(run, broken, "--resume", "--seed", "1"), capture_output=True, text=True, env=env)
    assert other.returncode == 2
    assert other.stderr.strip().splitlines()[-1] == (
        f"tempovla eval: error: cannot resume {log}: it was written with seed=0, this run has seed=1"
    )


@pytest.fixture(scope="module")
def served(run: Path):
    """``tempovla serve`` of the same run, a real process on loopback (any free port, read from its stdout line),
    on one torch thread like the evaluation's workers: on some CPUs (an AMD EPYC here) two intra-op threads sum a
    matmul in another order, and the path then differs from the local run's by about 1e-9 m."""
    pytest.importorskip("websockets", reason="needs the serve extra: pip install -e '.[serve]'")
    proc = subprocess.Popen(
        [sys.executable, "-m", "tempovla.serve.cli", "--run", str(run), "--port", "0", "--quiet", "--threads", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if "listening on ws://" in line:
            break
    else:
        pytest.fail("tempovla serve did not start:\n" + "".join(lines[-20:]))
    yield line.split("listening on ")[1].split()[0]
    proc.terminate()
    assert proc.wait(30) == 0


def test_a_served_run_gives_the_same_episodes_as_the_run_evaluated_locally(
    served: str, process_results: dict, tmp_path: Path
) -> None:
    """Issue 14: ``--policy NAME=ws://`` is the same evaluation. The server draws the same noise as the local run
    (the episode's seed and the chunk's draw index go with every request), so every episode matches to the bit:
    success, steps, chunk speeds and the end-effector path."""
    from dataclasses import replace

    res = evaluate({"tempo": served}, CONFIG, progress=False, episodes_log=tmp_path / "ep.jsonl")
    local = process_results["per_episode"]
    assert [e["run"] for e in res["per_episode"]] == [served] * len(local)
    for e in res["per_episode"]:
        assert e["seen_in_training"] is None  # the served policy's training data is not known here
    drop = (*TIMING, "seen_in_training")
    assert [{k: v for k, v in e.items() if k not in drop} for e in res["per_episode"]] == [
        {k: v for k, v in e.items() if k not in drop} for e in local
    ]
    assert len({tuple(e["chunk_speeds"]) for e in local}) > 1  # the conditions differ, so the equality says something
    same = ("condition", "episodes", "successes", "success_rate", "steps", "model_ratio", "budget", "errors")
    assert [{k: r.get(k) for k in same} for r in res["results"]] == [
        {k: r.get(k) for k in same} for r in process_results["results"]
    ]
    assert res["config"]["checkpoints"]["tempo"] == process_results["config"]["checkpoints"]["tempo"]
    # the resume log works as for a run: nothing is left to do, and the same episodes come back
    again = evaluate({"tempo": served}, CONFIG, progress=False, episodes_log=tmp_path / "ep.jsonl", resume=True)
    assert comparable(again["per_episode"]) == comparable(res["per_episode"])
    with pytest.raises(ValueError, match="use --backend process"):
        evaluate({"tempo": served}, replace(CONFIG, backend="ray"), progress=False)


def test_eval_cli_takes_served_policies_and_names_a_bad_spec() -> None:
    from tempovla.eval.cli import _policies

    assert _policies(["runs/a"], ["b=ws://127.0.0.1:9"]) == {"a": "runs/a", "b": "ws://127.0.0.1:9"}
    with pytest.raises(ValueError, match="expected NAME=ws://HOST:PORT"):
        _policies([], ["ws://127.0.0.1:9"])
    with pytest.raises(ValueError, match="two policies are named 'a'"):
        _policies(["runs/a"], ["a=ws://127.0.0.1:9"])
    with pytest.raises(ValueError, match="nothing to evaluate"):
        _policies([], None)
    with pytest.raises(ValueError, match=r"cannot reach the served policy at ws://127\.0\.0\.1:9"):
        evaluate({"x": "ws://127.0.0.1:9"}, CONFIG, progress=False)


def test_the_sampler_steps_reach_the_policy_and_are_recorded(run: Path, process_results: dict) -> None:
    import dataclasses

    cfg = dataclasses.replace(CONFIG, speeds=(1.0,), schedulers=(), episodes_per_task=1, num_inference_steps=3)
    res = evaluate({"tempo": str(run)}, cfg, progress=False)
    assert res["protocol"]["num_inference_steps"] == 3 and process_results["protocol"]["num_inference_steps"] == 10
    (three,) = res["per_episode"]
    (ten,) = [r for r in process_results["per_episode"] if r["condition"] == "fixed:1" and r["episode"] == 3]
    # the same state and starting noise, integrated in 3 Euler steps instead of 10: other actions, another gap
    assert three["init_state_index"] == ten["init_state_index"] and three["steps"] == ten["steps"] == 15
    assert three["controller_gap_pos"] != ten["controller_gap_pos"]
    with pytest.raises(ValueError, match="num_inference_steps must be >= 1, got 0"):
        dataclasses.replace(CONFIG, num_inference_steps=0)


def test_the_phase_scheduler_watches_only_positions_the_observation_has():
    from tempovla.eval.jobs import observed_object_keys

    # libero_goal "put the bowl in the top drawer": the drawer region is a fixture's, with no position key
    keys = observed_object_keys(
        ["akita_black_bowl_1", "wooden_cabinet_1_top_region"], {"akita_black_bowl_1", "plate_1"}
    )
    assert keys == ["akita_black_bowl_1_pos"]
    # a region of a movable object is its owner's position, named once
    movable = {"alphabet_soup_1", "basket_1"}
    assert observed_object_keys(["alphabet_soup_1", "basket_1_contain_region", "basket_1"], movable) == [
        "alphabet_soup_1_pos",
        "basket_1_pos",
    ]
    # "open the middle drawer": nothing movable, so the scheduler's default (every object) applies
    assert observed_object_keys(["wooden_cabinet_1_middle_region"], {"akita_black_bowl_1"}) == []


@pytest.mark.sim
def test_every_phase_key_of_a_drawer_task_is_in_its_observation():
    from tempovla.eval.jobs import object_keys_of
    from tempovla.sim.env import make_env

    keys = object_keys_of("libero_goal", 3)  # the bowl into the top drawer
    assert keys == ["akita_black_bowl_1_pos"]
    with make_env("libero_goal", 3) as env:
        obs = env.reset(env.sample_init_state(0))
    assert all(k in obs for k in keys)
