"""Evaluation throughput: rollout overhead over the bare simulator, evaluate() worker scaling, a profile of env.step.

Every figure is a ratio against a baseline measured in the same process and run, so it holds under the machine's load
even where the absolute figures move (the cores may be shared):

  env.step     the same actions from the same initial state, robosuite's own physics path
               (``LiberoEnv._fast_physics(False)``) vs the default fast path (the controller's repeated
               ``mj_forward`` skipped, ``mj_step2`` on the stages already forwarded); the final MuJoCo states must be
               identical.
  rollout      ``tempovla.control.rollout.rollout`` of a trained policy (``TorchChunkPolicy`` over ``load_policy``) at
               speed 1, vs bare ``env.step`` replaying the actions that rollout executed, from the same reset (target:
               overhead <= 1.3x); the rollout's time split into policy inference, simulator and the rest of the loop.
  evaluate     episodes/s of ``evaluate(...)`` with ``workers=1`` vs ``workers=2`` on the same episodes (target >=
               1.7x), each call in a fresh process as ``tempovla eval`` runs. Kept short (1 task x 4 episodes x speed
               1, ``max_steps`` 60) so that a weak policy's failures do not dominate; as the start of the worker
               processes (spawn, imports, simulator, text encoder) weighs on so few episodes, each configuration also
               runs 8 episodes, and the steady state (2 x the median episode time with one worker / that with two
               side by side) is shown beside.
  profile      exclusive wall time of one env.step by section (MuJoCo, robosuite's controller loop, observables,
               LIBERO's reward / success check, tempovla's ``LiberoEnv._obs``), both physics paths.

Without ``--run`` a tiny policy is trained first, once, into ``runs/bench_eval/`` (``tempovla generate`` of 3 demos of
libero_object task 0, then ``tempovla train --preset tiny --steps 200``), and reused by later runs.

Usage:  python benchmarks/bench_eval.py [--run RUN] [--episodes 4] [--max-steps 100] [--eval-episodes 4] [--json]
Targets (issue #13, item 6): rollout <= 1.3x bare env.step; evaluate workers=2 >= 1.7x workers=1.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # as the evaluator's workers: one thread each, before torch loads

import argparse
import json
import statistics
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

SUITE, TASK = "libero_object", 0
DEFAULT_ROOT = Path("runs/bench_eval")


# ------------------------------------------------------------------------------------------------------------ policy
def ensure_run(root: Path) -> Path:
    """A tiny trained run under ``root`` (generated and trained on the first call, reused afterwards)."""
    from tempovla.policy.train import checkpoints

    run, data = root / "run", root / "data"
    if (run / "config.json").is_file() and checkpoints(run):
        return run
    if run.exists():
        raise SystemExit(f"{run} exists but holds no finished run: remove it, or pass --run")
    cli = [sys.executable, "-m", "tempovla.cli"]
    generate = ["generate", "--suite", SUITE, "--tasks", str(TASK), "--episodes-per-task", "3", "--out", str(data)]
    train = ["train", "--preset", "tiny", "--data", str(data), "--speeds", "0.5,1,1.5", "--steps", "200"]
    train += ["--out", str(run), "--threads", "1", "--no-progress"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    root.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    subprocess.run([*cli, *generate, "--no-progress"], check=True, env=env)
    subprocess.run([*cli, *train], check=True, env=env)
    print(f"(trained {run} in {time.perf_counter() - t:.0f} s)", file=sys.stderr)
    return run


# ----------------------------------------------------------------------------------------------------------- rollout
class Recorder:
    """The env as the rollout sees it, keeping the actions it executes, how long its reset and its steps took."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.actions: list[np.ndarray] = []
        self.reset_kwargs: dict[str, Any] = {}
        self.reset_s = self.step_s = 0.0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def reset(self, init_state: np.ndarray, **kwargs: Any):
        t = time.perf_counter()
        obs = self.env.reset(init_state, **kwargs)
        self.reset_s = time.perf_counter() - t
        self.reset_kwargs, self.actions, self.step_s = kwargs, [], 0.0
        return obs

    def step(self, action: np.ndarray):
        self.actions.append(np.array(action, dtype=np.float64))
        t = time.perf_counter()
        out = self.env.step(action)
        self.step_s += time.perf_counter() - t
        return out


def replay_s(env: Any, init_state: np.ndarray, reset_kwargs: dict, actions: list[np.ndarray]) -> float:
    """Seconds of bare ``env.step`` over ``actions`` after the same reset (the reset itself not timed)."""
    env.reset(init_state, **reset_kwargs)
    t = time.perf_counter()
    for a in actions:
        env.step(a)
    return time.perf_counter() - t


def bench_rollout(env: Any, run: Path, states: np.ndarray, episodes: int, max_steps: int) -> dict[str, Any]:
    from tempovla.control.rollout import RolloutConfig, rollout
    from tempovla.control.schedulers import make_scheduler
    from tempovla.eval.jobs import episode_seed
    from tempovla.policy.adapter import TorchChunkPolicy
    from tempovla.policy.train import load_policy

    policy = TorchChunkPolicy(load_policy(run))
    policy(env.reset(states[0]), env.language_instruction, 1.0)  # the first call loads the text encoder (seconds)
    rec = Recorder(env)
    loop = policy_s = sim_in_loop = sim = 0.0
    steps, chunks, successes, identical = 0, 0, 0, True
    per_episode = []
    for ep in range(episodes):
        policy.reseed(episode_seed(0, TASK, ep))
        out = rollout(
            rec, policy, states[ep], scheduler=make_scheduler("fixed:1"), config=RolloutConfig(max_steps=max_steps)
        )
        if out["error"]:
            raise RuntimeError(f"rollout of episode {ep} failed: {out['error']}")
        final = env.get_sim_state()
        bare = replay_s(env, states[ep], rec.reset_kwargs, rec.actions)
        identical &= bool(np.array_equal(env.get_sim_state(), final))  # the replay did the very same simulation
        loop += out["wall_s"] - rec.reset_s
        policy_s += out["policy_s"]
        sim_in_loop += rec.step_s
        sim += bare
        steps += out["steps"]
        chunks += len(out["chunk_speeds"])
        successes += bool(out["success"])
        per_episode.append({"steps": out["steps"], "success": out["success"], "actions": rec.actions})
    return {
        "episodes": episodes,
        "steps": steps,
        "chunks": chunks,
        "successes": successes,
        "rollout_ms_per_step": 1000 * loop / steps,
        "bare_step_ms_per_step": 1000 * sim / steps,
        "overhead": loop / sim,
        # the split of the rollout's own time: the policy's calls, its env.step calls, the rest of the loop
        "policy_share": policy_s / loop,
        "simulator_share": sim_in_loop / loop,
        "rest_share": 1 - (policy_s + sim_in_loop) / loop,
        "rest_ms_per_step": 1000 * (loop - policy_s - sim_in_loop) / steps,
        "policy_ms_per_chunk": 1000 * policy_s / max(chunks, 1),
        "replay_identical": identical,
        "_actions": [e["actions"] for e in per_episode],
        "_reset_kwargs": rec.reset_kwargs,
    }


# ---------------------------------------------------------------------------------------------------------- env.step
def bench_step(
    env: Any, states: np.ndarray, actions: list[list[np.ndarray]], reset_kwargs: dict, rounds: int
) -> dict[str, Any]:
    """ms per env.step of robosuite's path vs the fast path, alternating rounds over the same episodes' actions."""
    times: dict[bool, list[float]] = {False: [], True: []}
    finals: dict[bool, list[np.ndarray]] = {False: [], True: []}
    n = sum(len(a) for a in actions)
    try:
        for _ in range(rounds):
            for fast in (False, True):
                env._fast_physics(fast)
                total, ends = 0.0, []
                for ep, acts in enumerate(actions):
                    total += replay_s(env, states[ep], reset_kwargs, acts)
                    ends.append(env.get_sim_state())
                times[fast].append(1000 * total / n)
                finals[fast] = ends
    finally:
        env._fast_physics(True)
    slow, fast = statistics.median(times[False]), statistics.median(times[True])
    same = all(np.array_equal(a, b) for a, b in zip(finals[False], finals[True], strict=True))
    return {
        "steps": n,
        "rounds": rounds,
        "robosuite_ms_per_step": slow,
        "fast_ms_per_step": fast,
        "speedup": slow / fast,
        "identical": same,
        "robosuite_rounds": times[False],
        "fast_rounds": times[True],
    }


# ----------------------------------------------------------------------------------------------------------- profile
class Sections:
    """Exclusive wall time per section: each wrapped call's time, less that of the wrapped calls inside it."""

    def __init__(self) -> None:
        self.excl: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._stack: list[float] = []

    def wrap(self, section: str, fn: Any) -> Any:
        def timed(*args: Any, **kwargs: Any) -> Any:
            self._stack.append(0.0)
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = time.perf_counter() - t
                inner = self._stack.pop()
                self.excl[section] += dt - inner
                self.calls[section] += 1
                if self._stack:
                    self._stack[-1] += dt

        return timed


MUJOCO_SECTIONS = {"mj_step": "MuJoCo mj_step / mj_step2", "mj_step2": "MuJoCo mj_step / mj_step2"}
PROFILE_ROWS = (
    "MuJoCo mj_step / mj_step2",
    "MuJoCo mj_forward",
    "MuJoCo other (Jacobians, mass matrix)",
    "robosuite controller loop (OSC compute)",
    "robosuite observables (update + get)",
    "LIBERO reward / success check",
    "tempovla LiberoEnv._obs",
    "robosuite step loop and the rest",
)


def profile_step(
    env: Any, states: np.ndarray, actions: list[list[np.ndarray]], reset_kwargs: dict, fast: bool
) -> dict[str, Any]:
    """Shares of one env.step's time by section (``fast``: the default physics path, else robosuite's)."""
    import mujoco

    env._fast_physics(fast)
    sec = Sections()
    raw = env.raw
    patched_mujoco = {}
    for name in dir(mujoco):
        fn = getattr(mujoco, name)
        if name.startswith("mj_") and callable(fn) and not isinstance(fn, type):
            if name == "mj_forward":
                section = "MuJoCo mj_forward"
            else:
                section = MUJOCO_SECTIONS.get(name, "MuJoCo other (Jacobians, mass matrix)")
            patched_mujoco[name] = fn
            setattr(mujoco, name, sec.wrap(section, fn))
    # instance attributes shadow the class methods robosuite calls through self; the previous ones are put back
    targets = [
        (raw, "_pre_action", "robosuite controller loop (OSC compute)"),
        (raw, "_update_observables", "robosuite observables (update + get)"),
        (raw, "_get_observations", "robosuite observables (update + get)"),
        (raw, "_post_action", "LIBERO reward / success check"),
        (raw, "_check_success", "LIBERO reward / success check"),
        (env, "_obs", "tempovla LiberoEnv._obs"),
    ]
    saved = [(obj, name, vars(obj).get(name)) for obj, name, _ in targets]
    try:
        for obj, name, section in targets:
            setattr(obj, name, sec.wrap(section, getattr(obj, name)))
        total, n = 0.0, 0
        excl: dict[str, float] = defaultdict(float)
        calls: dict[str, int] = defaultdict(int)
        for ep, acts in enumerate(actions):
            env.reset(states[ep], **reset_kwargs)
            sec.excl.clear()  # the reset is not a step
            sec.calls.clear()
            t = time.perf_counter()
            for a in acts:
                env.step(a)
            total += time.perf_counter() - t
            n += len(acts)
            for k, v in sec.excl.items():
                excl[k] += v
            for k, v in sec.calls.items():
                calls[k] += v
    finally:
        for name, fn in patched_mujoco.items():
            setattr(mujoco, name, fn)
        for obj, name, old in saved:
            vars(obj).pop(name, None)
            if old is not None:
                setattr(obj, name, old)
        env._fast_physics(True)
    excl["robosuite step loop and the rest"] = total - sum(excl.values())
    return {
        "steps": n,
        "ms_per_step": 1000 * total / n,
        "share": {row: excl.get(row, 0.0) / total for row in PROFILE_ROWS},
        "ms": {row: 1000 * excl.get(row, 0.0) / n for row in PROFILE_ROWS},
        "mj_forward_per_step": calls.get("MuJoCo mj_forward", 0) / n,
    }


# ---------------------------------------------------------------------------------------------------------- evaluate
RECORD_KEYS = ("episode", "success", "steps", "chunk_speeds", "wall_s")


def eval_child(run: str, workers: int, episodes: int, max_steps: int) -> None:
    """One timed ``evaluate()`` call in this (fresh) process; prints its wall time and records as one JSON line."""
    import torch

    torch.set_num_threads(1)
    from tempovla.eval.evaluate import EvalConfig, evaluate

    cfg = EvalConfig(
        suite=SUITE,
        speeds=(1.0,),
        episodes_per_task=episodes,
        first_episode=0,
        tasks=(TASK,),
        max_steps=max_steps,
        workers=workers,
        seed=0,
    )
    t = time.perf_counter()
    res = evaluate({"bench": run}, cfg, progress=False)
    wall = time.perf_counter() - t
    records = [{k: e[k] for k in RECORD_KEYS} for e in res["per_episode"]]
    print(json.dumps({"wall_s": wall, "records": records}))


def timed_evaluate(run: Path, workers: int, episodes: int, max_steps: int) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--run", str(run), "--eval-child", str(workers), str(episodes), str(max_steps)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-4000:])
        raise RuntimeError(f"evaluate(workers={workers}, {episodes} episodes) failed with exit code {proc.returncode}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def bench_evaluate(run: Path, episodes: int, max_steps: int) -> dict[str, Any]:
    """workers=1 vs workers=2, each ``evaluate()`` in a fresh process (as ``tempovla eval`` runs), on ``episodes`` and
    on ``2 * episodes`` episodes; the steady state (workers started) from the median episode time of the longer runs,
    where each worker's first episode (it loads the text encoder) is an outlier the median ignores."""
    n1, n2 = episodes, 2 * episodes
    res = {(w, n): timed_evaluate(run, w, n, max_steps) for n in (n1, n2) for w in (1, 2)}
    wall = {k: v["wall_s"] for k, v in res.items()}
    recs = {w: res[(w, n2)]["records"] for w in (1, 2)}
    same = [{k: e[k] for k in RECORD_KEYS if k != "wall_s"} for e in recs[1]] == [
        {k: e[k] for k in RECORD_KEYS if k != "wall_s"} for e in recs[2]
    ]
    median_s = {w: statistics.median(e["wall_s"] for e in recs[w]) for w in (1, 2)}
    return {
        "episodes": n1,
        "max_steps": max_steps,
        "wall_s": {f"workers_{w}_episodes_{n}": wall[(w, n)] for w, n in wall},
        "episodes_per_s": {f"workers_{w}_episodes_{n}": n / wall[(w, n)] for w, n in wall},
        "ratio": wall[(1, n1)] / wall[(2, n1)],
        "ratio_2x_episodes": wall[(1, n2)] / wall[(2, n2)],
        "median_episode_s": {f"workers_{w}": median_s[w] for w in (1, 2)},
        "steady_state_ratio": 2 * median_s[1] / median_s[2],
        "mean_steps": statistics.mean(e["steps"] for e in recs[1]),
        "successes": sum(bool(e["success"]) for e in recs[1]),
        "same_records": same,
    }


# -------------------------------------------------------------------------------------------------------------- main
def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", help=f"a tempovla train run (default: train a tiny one into {DEFAULT_ROOT}/, reused)")
    p.add_argument("--episodes", type=int, default=4, help="rollout episodes (fixed initial states 0..N-1)")
    p.add_argument("--max-steps", type=int, default=100, help="step budget of each rollout episode")
    p.add_argument("--step-rounds", type=int, default=3, help="alternating env.step rounds; the median is shown")
    p.add_argument("--eval-episodes", type=int, default=4, help="evaluate(): episodes of task 0 at speed 1")
    p.add_argument("--eval-max-steps", type=int, default=60, help="evaluate(): step budget at 1x")
    p.add_argument("--eval-child", nargs=3, type=int, help=argparse.SUPPRESS)  # workers episodes max_steps
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    if args.eval_child:
        eval_child(args.run, *args.eval_child)
        return

    import torch

    torch.set_num_threads(1)
    from tempovla.sim.env import init_states, make_env

    run = Path(args.run) if args.run else ensure_run(DEFAULT_ROOT)
    load_before = os.getloadavg()[0]
    states = init_states(SUITE, TASK)
    env = make_env(SUITE, TASK)
    try:
        roll = bench_rollout(env, run, states, args.episodes, args.max_steps)
        actions, reset_kwargs = roll.pop("_actions"), roll.pop("_reset_kwargs")
        step = bench_step(env, states, actions, reset_kwargs, args.step_rounds)
        prof = {
            fast: profile_step(env, states, actions, reset_kwargs, fast == "fast") for fast in ("robosuite", "fast")
        }
    finally:
        env.close()
    ev = bench_evaluate(run, args.eval_episodes, args.eval_max_steps)
    result = {
        "suite": SUITE,
        "task": TASK,
        "run": str(run),
        "env_step": step,
        "rollout": roll,
        "evaluate": ev,
        "profile": prof,
        "load_average_1min": [load_before, os.getloadavg()[0]],
        "cpus": os.cpu_count(),
    }
    if args.json:
        print(json.dumps(result))
        return
    print(
        f"{SUITE} task {TASK}  run={run}  cpus={os.cpu_count()}  torch threads 1  "
        f"load average {load_before:.1f} -> {os.getloadavg()[0]:.1f}"
    )
    print(
        f"env.step, the rollouts' {step['steps']} actions, {step['rounds']} alternating rounds (median): "
        f"robosuite's physics path {step['robosuite_ms_per_step']:.2f} ms/step   fast path (default) "
        f"{step['fast_ms_per_step']:.2f} ms/step   speed-up {step['speedup']:.2f}x   "
        f"final states identical: {'yes' if step['identical'] else 'NO'}"
    )
    print(
        f"rollout vs bare env.step: {roll['episodes']} episodes at speed 1, max_steps {args.max_steps}, "
        f"{roll['steps']} steps, {roll['chunks']} chunks, {roll['successes']} successes"
    )
    print(
        f"  rollout {roll['rollout_ms_per_step']:.2f} ms/step   bare env.step replaying the same actions "
        f"{roll['bare_step_ms_per_step']:.2f} ms/step   overhead {roll['overhead']:.2f}x   target <= 1.3x   "
        f"(replay identical: {'yes' if roll['replay_identical'] else 'NO'})"
    )
    print(
        f"  rollout time: policy inference {100 * roll['policy_share']:.1f}% ({roll['policy_ms_per_chunk']:.2f} ms per "
        f"chunk)   simulator (its env.step calls) {100 * roll['simulator_share']:.1f}%   rest of the loop "
        f"{100 * roll['rest_share']:.1f}% ({roll['rest_ms_per_step']:.2f} ms/step: controller gap, success check, path)"
    )
    print(
        f"evaluate(), each call in a fresh process: task {TASK} x {ev['episodes']} episodes x speed 1, max_steps "
        f"{ev['max_steps']} (short, so that a weak policy's failures do not dominate; {ev['successes']} of "
        f"{2 * ev['episodes']} successes, {ev['mean_steps']:.0f} steps per episode)"
    )
    e1, e2 = ev["episodes"], 2 * ev["episodes"]
    for n, ratio, target in ((e1, ev["ratio"], "   target >= 1.7x"), (e2, ev["ratio_2x_episodes"], "")):
        print(
            f"  {n} episodes: workers=1 {ev['episodes_per_s'][f'workers_1_episodes_{n}']:.2f} episodes/s "
            f"({ev['wall_s'][f'workers_1_episodes_{n}']:.1f} s)   workers=2 "
            f"{ev['episodes_per_s'][f'workers_2_episodes_{n}']:.2f} episodes/s "
            f"({ev['wall_s'][f'workers_2_episodes_{n}']:.1f} s)   ratio {ratio:.2f}x{target}"
        )
    m1, m2 = ev["median_episode_s"]["workers_1"], ev["median_episode_s"]["workers_2"]
    print(
        f"  steady state (median episode {m1:.2f} s with 1 worker, {m2:.2f} s each with 2 side by side): "
        f"2 x {m1:.2f} / {m2:.2f} = {ev['steady_state_ratio']:.2f}x   same records: "
        f"{'yes' if ev['same_records'] else 'NO'}"
    )
    fast, slow = prof["fast"], prof["robosuite"]
    print(f"profile of env.step ({fast['steps']} steps, exclusive wall time per section):")
    print(f"  {'section':42s} {'robosuite path':>20s} {'fast path (default)':>22s}")
    for row in PROFILE_ROWS:
        print(
            f"  {row:42s} {slow['ms'][row]:7.2f} ms {100 * slow['share'][row]:5.1f}%"
            f"       {fast['ms'][row]:7.2f} ms {100 * fast['share'][row]:5.1f}%"
        )
    print(
        f"  {'total':42s} {slow['ms_per_step']:7.2f} ms         {fast['ms_per_step']:7.2f} ms   "
        f"(mj_forward calls per step: {slow['mj_forward_per_step']:.0f} -> {fast['mj_forward_per_step']:.0f})"
    )


if __name__ == "__main__":
    main()
