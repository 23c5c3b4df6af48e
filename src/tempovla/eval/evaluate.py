"""Evaluate trained policies across commanded speeds and schedulers: the paper's Tables 2, 3 and 6.

Results are plain dicts, ``{"format", "version", "config", "results": [...], "per_episode": [...]}``:

* one row per (policy, condition): ``policy``, ``speed`` (a number, or ``"dynamic"`` for a scheduler),
  ``success_rate`` in [0, 1], ``steps`` (mean over successes), ``model_ratio`` (Steps at 1x / Steps at s, as in the
  paper's Table 3), ``data_ratio`` (the realised VSTA ratio on the policy's own training data), ``controller_gap_pos``
  (m), ``controller_gap_rot`` (rad), ``per_suite``, and for dynamic rows ``realised_speedup`` and the scheduler's
  faults;
* one record per episode (without the end-effector path, which only feeds the plots).

Episodes run in worker processes (``workers``), each with one torch thread; every worker loads a policy once and keeps
one simulator per task.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: Written into every results JSON, so a reader can tell the file and its layout version.
RESULTS_FORMAT = "tempovla.eval"
RESULTS_VERSION = 1


@dataclass(frozen=True)
class EvalConfig:
    """What to evaluate.

    Args:
        suite: LIBERO suite.
        speeds: fixed commanded speeds (each a row).
        schedulers: scheduler specs evaluated as "dynamic" rows (e.g. ``("phase",)``).
        episodes_per_task: episodes per task, on the suite's fixed initial states ``first_episode ..
            first_episode + N - 1``.
        first_episode: the first fixed initial state. ``tempovla generate`` starts attempt ``a`` from state
            ``a mod 50`` (each demo's ``init_state_index`` attribute records it), so with few failed attempts the
            demos cover states ``0 .. D-1`` and ``first_episode >= D`` evaluates on initial states no demonstration
            saw; a disjoint range gives held-out episodes for tuning a scheduler. Past the suite's 50 states the
            episodes wrap around.
        tasks: task indices (default: all of the suite's tasks).
        execute_steps: actions executed per chunk (k).
        max_steps: step budget at 1x (default: the suite's LIBERO budget); raised by 1 / speed below 1x.
        workers: worker processes.
        seed: seeds the policy's sampling noise (per episode: seed, task, episode).
        num_inference_steps: Euler steps of the flow-matching sampler.
        controller: execution-side controller preset (``tempovla.sim.controller``), reported in the results.
        single_speed_everywhere: also run single-speed policies (the baseline, trained on one speed) at the other
            speeds and schedulers. Off by default: such a policy has no speed input to follow, so, as in the paper's
            Table 3, it is evaluated at its training speed only.
    """

    suite: str = "libero_object"
    speeds: tuple[float, ...] = (0.5, 0.75, 1.0, 1.25, 1.5)
    schedulers: tuple[str, ...] = ()
    episodes_per_task: int = 10
    first_episode: int = 0
    tasks: tuple[int, ...] | None = None
    execute_steps: int = 5
    max_steps: int | None = None
    workers: int = 1
    seed: int = 0
    num_inference_steps: int = 10
    vlm_options: dict = field(default_factory=dict)
    controller: str = "default"
    single_speed_everywhere: bool = False

    def __post_init__(self) -> None:
        from tempovla.sim.controller import controller_preset

        controller_preset(self.controller)
        for s in self.speeds:
            if not (s > 0 and math.isfinite(s)):
                raise ValueError(f"commanded speeds must be positive and finite, got {s!r}")
        if self.episodes_per_task < 1:
            raise ValueError(f"episodes_per_task must be >= 1, got {self.episodes_per_task}")
        if self.first_episode < 0:
            raise ValueError(f"first_episode must be >= 0, got {self.first_episode}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if not self.speeds and not self.schedulers:
            raise ValueError("nothing to evaluate: give at least one speed or scheduler")

    @property
    def conditions(self) -> list[str]:
        """Every condition, in table order: ``fixed:<s>`` per speed, then the scheduler specs."""
        return [f"fixed:{s:g}" for s in self.speeds] + list(self.schedulers)


class TorchChunkPolicy:
    """Adapts a trained :class:`~tempovla.policy.model.TempoPolicy` to the rollout's chunk-policy call."""

    def __init__(self, model: Any, *, num_inference_steps: int = 10, seed: int = 0) -> None:
        import torch

        self.model = model
        self.num_steps = num_inference_steps
        self.generator = torch.Generator().manual_seed(seed)
        self.image_keys = tuple(model.config.image_keys)

    def reseed(self, seed: int) -> None:
        self.generator.manual_seed(seed)

    def __call__(self, obs, instruction: str, speed: float) -> np.ndarray:
        import torch

        c = self.model.config
        noise = torch.randn(1, c.horizon, c.action_dim, generator=self.generator)
        batch = {"state": obs["state"], "instruction": instruction}
        for key in self.image_keys:
            batch[f"images/{key}"] = obs[key]
        return self.model.sample_actions(batch, speed=speed, num_steps=self.num_steps, noise=noise)[0].numpy()


def needs_camera(image_keys: Sequence[str], condition: str) -> bool:
    """Whether a job renders the cameras: only when someone looks, an image policy or a VLM scheduler (rendering
    costs a factor of about 10 in simulator speed on CPU)."""
    return bool(image_keys) or condition.partition(":")[0] == "vlm"


def episode_seed(seed: int, task: int, episode: int) -> int:
    """The policy's noise seed of one episode (tuples of ints hash the same in every process and run)."""
    return hash((seed, task, episode)) % (2**31)


# ---------------------------------------------------------------------------------------------------- worker side
_WORKER: dict[str, Any] = {}


def _worker_init() -> None:
    import torch

    torch.set_num_threads(1)
    _WORKER.clear()


def _run_job(job: dict) -> list[dict]:
    """Run the episodes of one (policy, task, condition) job in this process."""
    from tempovla.control.rollout import RolloutConfig, rollout
    from tempovla.control.schedulers import make_scheduler
    from tempovla.policy.train import load_policy
    from tempovla.sim.controller import make_controlled_env
    from tempovla.sim.env import MAX_STEPS, init_states

    run = job["run"]
    if ("policy", run) not in _WORKER:
        _WORKER[("policy", run)] = TorchChunkPolicy(load_policy(run), num_inference_steps=job["num_inference_steps"])
    policy = _WORKER[("policy", run)]
    key = ("env", job["suite"], job["task"], job["images"], job["controller"])
    if key not in _WORKER:
        for old in [k for k in _WORKER if k[0] == "env"]:
            _WORKER.pop(old).close()
        _WORKER[key] = make_controlled_env(job["suite"], job["task"], job["controller"], images=job["images"])
    env = _WORKER[key]
    skey = ("states", job["suite"], job["task"])
    if skey not in _WORKER:  # building LIBERO's benchmark object is slow and chatty: once per task and process
        _WORKER[skey] = init_states(job["suite"], job["task"])
    states = _WORKER[skey]
    spec = job["condition"]
    scheduler = make_scheduler(spec, object_keys=job["object_keys"], **job["vlm_options"])
    cfg = RolloutConfig(execute_steps=job["execute_steps"], max_steps=job["max_steps"] or MAX_STEPS[job["suite"]])
    out = []
    for ep in job["episodes"]:
        policy.reseed(episode_seed(job["seed"], job["task"], ep))
        rec = rollout(env, policy, states[ep % len(states)], scheduler=scheduler, config=cfg)
        rec.update(
            {
                "policy": job["policy"],
                "run": run,
                "condition": spec,
                "suite": job["suite"],
                "task": job["task"],
                "episode": ep,
                "controller": job["controller"],
            }
        )
        out.append(rec)
    if hasattr(scheduler, "close"):
        scheduler.close()
    return out


def object_keys_of(suite: str, task: int) -> list[str]:
    """Position keys of the task's objects of interest (for the phase scheduler)."""
    from tempovla.sim.env import make_env

    with make_env(suite, task) as env:
        names = list(getattr(env.raw, "obj_of_interest", []) or [])
    return [f"{n}_pos" for n in names]


# ------------------------------------------------------------------------------------------------------ aggregation
def data_ratio_of_run(run: str | os.PathLike, speeds: Sequence[float]) -> dict[float, float | None]:
    """The realised VSTA Data Ratio of each speed on the run's own training data (its re-timing mode and seed)."""
    from tempovla.data import read_episodes
    from tempovla.policy.train import run_config
    from tempovla.retime import ActionLayout
    from tempovla.retime.stats import dataset_stats

    _, tcfg = run_config(Path(run))
    try:
        episodes = read_episodes(tcfg.data, load_obs=False)
    except ValueError:
        return dict.fromkeys(speeds)
    layout = ActionLayout.preset(tcfg.layout)
    stats = dataset_stats(
        [e.actions for e in episodes], layout, list(speeds), mode=tcfg.retime_mode, seed=0, tempo=False
    )
    return {row["speed"]: row["data_ratio"] for row in stats["speeds"]}


def aggregate(
    per_episode: list[dict],
    policies: Sequence[str],
    speeds: Sequence[float],
    schedulers: Sequence[str],
    data_ratios: dict[str, dict[float, float | None]] | None = None,
) -> list[dict]:
    """Rows of the results table from per-episode records (see the module docstring).

    ``data_ratios[policy][speed]`` is the realised VSTA ratio of that policy's training data (None: not known).
    """
    rows = []
    for name in policies:
        ratios = (data_ratios or {}).get(name, {})
        conditions = [(f"fixed:{s:g}", float(s)) for s in speeds] + [(spec, "dynamic") for spec in schedulers]
        one_x_steps = None
        for cond, speed in conditions:
            eps = [e for e in per_episode if e["policy"] == name and e["condition"] == cond]
            if not eps:
                continue
            wins = [e for e in eps if e["success"]]
            steps = float(np.mean([e["steps"] for e in wins])) if wins else None
            if speed == 1.0:
                one_x_steps = steps
            per_suite = {}
            for suite in sorted({e["suite"] for e in eps}):
                se = [e for e in eps if e["suite"] == suite]
                per_suite[suite] = {"success_rate": sum(e["success"] for e in se) / len(se), "episodes": len(se)}
            row = {
                "policy": name,
                "condition": cond,
                "speed": speed,
                "episodes": len(eps),
                "successes": len(wins),
                "success_rate": len(wins) / len(eps),
                "steps": steps,
                "model_ratio": None,
                "data_ratio": 1.0 if speed == 1.0 else ratios.get(speed) if speed != "dynamic" else None,
                "controller_gap_pos": _mean(e["controller_gap_pos"] for e in eps),
                "controller_gap_rot": _mean(e["controller_gap_rot"] for e in eps),
                "clipped_fraction": _mean(e["clipped_fraction"] for e in eps),
                "mean_commanded_speed": _mean(e["mean_speed"] for e in eps),
                "errors": sum(e["error"] is not None for e in eps),
                "per_suite": per_suite,
            }
            if speed == "dynamic":
                faults = [e["scheduler"].get("fault_count", 0) for e in eps]
                row["scheduler_faults"] = int(sum(faults)) + sum(e["scheduler_errors"] for e in eps)
                row["scheduler_blocked_s"] = float(sum(e["scheduler"].get("blocked_s", 0.0) for e in eps))
                row["time_at_speed"] = time_at_speed(eps)
            rows.append(row)
        for row in rows:
            if row["policy"] == name and one_x_steps and row["steps"]:
                row["model_ratio"] = one_x_steps / row["steps"]
                if row["speed"] == "dynamic":
                    row["realised_speedup"] = row["model_ratio"]
    return rows


def time_at_speed(episodes: Sequence[dict]) -> dict[str, float] | None:
    """Share of the executed steps at each commanded speed, over episodes, slowest first
    (``{"0.75": 0.25, ..., "1.5": 0.58}``); None when the records carry no per-step speeds (``record_path=False``)."""
    speeds = [s for e in episodes for s in e.get("step_speeds") or ()]
    if not speeds:
        return None
    values, counts = np.unique(np.asarray(speeds, dtype=np.float64), return_counts=True)
    return {f"{v:g}": float(c) / len(speeds) for v, c in zip(values, counts, strict=True)}


def _mean(values) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


# ----------------------------------------------------------------------------------------------------------- driver
def policy_conditions(run: str | os.PathLike, config: EvalConfig) -> list[str]:
    """The conditions one run is evaluated under: all of them, or a single-speed policy's own training speed only."""
    from tempovla.policy.train import run_config

    conditions = config.conditions
    _, tcfg = run_config(Path(run))
    if config.single_speed_everywhere or len(tcfg.speeds) > 1:
        return conditions
    own = f"fixed:{tcfg.speeds[0]:g}"
    if own not in conditions:
        raise ValueError(
            f"run {str(run)!r} was trained on speed {tcfg.speeds[0]:g} only and that speed is not among the evaluated "
            f"ones ({', '.join(conditions)}); add it, or pass single_speed_everywhere (--single-speed-everywhere)"
        )
    return [own]


def evaluate(policies: dict[str, str], config: EvalConfig, *, progress: bool = True) -> dict:
    """Evaluate named runs (``{"tempo": "runs/demo/tempo", ...}``) under ``config``; returns the results dict."""
    from tempovla.policy.train import run_config
    from tempovla.sim.env import check_suite, n_tasks

    check_suite(config.suite)
    if not policies:
        raise ValueError("no policy run given")
    for name, run in policies.items():
        if not (Path(run) / "config.json").is_file():
            raise ValueError(f"run {str(run)!r} of policy {name!r} has no config.json (is it a tempovla train run?)")
    tasks = config.tasks if config.tasks is not None else tuple(range(n_tasks(config.suite)))
    for t in tasks:
        if not 0 <= t < n_tasks(config.suite):
            raise ValueError(f"task index {t} is out of range for {config.suite} (0..{n_tasks(config.suite) - 1})")
    object_keys = {t: object_keys_of(config.suite, t) for t in tasks} if config.schedulers else {t: [] for t in tasks}
    conditions = config.conditions
    jobs = []
    for name, run in policies.items():
        run_conditions = policy_conditions(run, config)
        image_keys = run_config(run)[0].image_keys
        for task in tasks:
            for cond in run_conditions:
                jobs.append(
                    {
                        "policy": name,
                        "run": str(run),
                        "suite": config.suite,
                        "task": task,
                        "condition": cond,
                        "episodes": list(range(config.first_episode, config.first_episode + config.episodes_per_task)),
                        "execute_steps": config.execute_steps,
                        "max_steps": config.max_steps,
                        "seed": config.seed,
                        "images": needs_camera(image_keys, cond),
                        "num_inference_steps": config.num_inference_steps,
                        "object_keys": object_keys[task],
                        "vlm_options": dict(config.vlm_options),
                        "controller": config.controller,
                    }
                )
    per_episode: list[dict] = []
    total = len(jobs) * config.episodes_per_task
    from tqdm import tqdm

    bar = tqdm(total=total, desc=f"eval {config.suite}", unit="ep", disable=not progress)
    if config.workers == 1:
        _worker_init()
        for job in jobs:
            recs = _run_job(job)
            per_episode += recs
            bar.update(len(recs))
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(config.workers, initializer=_worker_init) as pool:
            for recs in pool.imap_unordered(_run_job, jobs):
                per_episode += recs
                bar.update(len(recs))
    bar.close()
    per_episode.sort(key=lambda e: (e["policy"], conditions.index(e["condition"]), e["task"], e["episode"]))
    ratios = {name: data_ratio_of_run(run, [s for s in config.speeds if s != 1.0]) for name, run in policies.items()}
    rows = aggregate(per_episode, list(policies), config.speeds, config.schedulers, ratios)
    return {
        "format": RESULTS_FORMAT,
        "version": RESULTS_VERSION,
        "config": {**asdict(config), "policies": {k: str(v) for k, v in policies.items()}},
        "results": rows,
        "per_episode": per_episode,
    }
