"""Evaluate trained policies across commanded speeds and schedulers: the paper's Tables 2, 3 and 6.

The protocol, recorded in every results JSON (``protocol``):

* **initial states**: episode ``i`` of a task starts from LIBERO's fixed initial state ``i`` (the 50 per task that
  openpi and LeRobot evaluate on); ``tempovla generate`` records demonstrations from fresh placements, so these states
  are held out by construction. The states each policy's training demonstrations started from (recorded in the run
  when it was trained) are checked against the evaluated states: an episode whose initial state a demonstration
  started from is flagged (``seen_in_training``), counted per row
  (``train_eval_overlap``) and warned about;
* **settle**: LIBERO's 10 no-op steps ``[0]*6 + [-1]`` after the reset, not counted in ``steps``;
* **budgets**: the suite's LIBERO budget B at 1x (220 / 280 / 300 / 520); one rule
  (:func:`tempovla.control.rollout.step_budget`): a fixed speed s < 1 gets ``ceil(B / s)``, a fixed s >= 1 and every
  dynamic schedule get B;
* **seeds**: the policy's sampling noise per episode from ``(seed, task, episode)``, LIBERO's env seed
  (:data:`tempovla.sim.env.ENV_SEED`).

Results are plain dicts, ``{"format", "version", "config", "protocol", "results": [...], "per_episode": [...]}``:
one row per (policy, condition) (:mod:`tempovla.eval.metrics`: success with its Wilson interval, steps, the paper's
Model Ratio and the paired one, Data Ratio, controller gap, overlap), and one record per episode (without the
end-effector path, which only feeds the plots).

Sweeps survive interruption: with ``episodes_log`` each finished episode is appended to a JSON-lines file (first line:
the configuration) and flushed; ``resume=True`` skips the episodes already there and gives the same results as an
uninterrupted run. Episodes run on a :mod:`~tempovla.eval.backends` backend: worker processes or a Ray cluster.

The parts, each in its module: the configuration and protocol (:mod:`~tempovla.eval.config`), the jobs
(:mod:`~tempovla.eval.jobs`), the training-data facts and the held-out check (:mod:`~tempovla.eval.held_out`), the
episodes log (:mod:`~tempovla.eval.episodes_log`), where episodes run (:mod:`~tempovla.eval.backends`) and the
metrics (:mod:`~tempovla.eval.metrics`); :func:`evaluate` here is the sweep that calls them in order.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from tempovla.eval.config import RESULTS_FORMAT, RESULTS_VERSION, EvalConfig, protocol, reference_budgets
from tempovla.eval.episodes_log import EpisodesLog, log_header, read_log
from tempovla.eval.held_out import check_held_out, training_facts
from tempovla.eval.jobs import EpisodeJob, build_jobs, policy_facts
from tempovla.eval.metrics import aggregate
from tempovla.policy.adapter import is_served

__all__ = ["EvalConfig", "evaluate"]


def evaluate(
    policies: dict[str, str],
    config: EvalConfig,
    *,
    progress: bool = True,
    episodes_log: str | os.PathLike | None = None,
    resume: bool = False,
) -> dict:
    """Evaluate named runs (``{"tempo": "runs/demo/tempo", ...}``) under ``config``; returns the results dict.

    Args:
        policies: policy name -> ``tempovla train`` run folder, or ``ws://HOST:PORT`` of a policy served by
            ``tempovla serve`` (evaluated exactly as a local run: the same noise per episode, the cameras its
            metadata asks for; its training data is not known here, so ``seen_in_training`` is None and the Data
            Ratio empty). Served policies run on the ``process`` backend only.
        config: what to evaluate, and where.
        progress: draw a progress bar.
        episodes_log: a JSON-lines file that each finished episode is appended to (flushed at once).
        resume: skip the episodes already in ``episodes_log`` (written under the same configuration; another one is
            refused with the differing field named). Without it an existing log is started over.
    """
    tasks, policy = check_request(policies, config, episodes_log, resume)
    # what the training data tells, known before the sweep: a leaky evaluation is warned about first
    facts = {name: training_facts(run, config.speeds) for name, run in policies.items()}
    held_out = check_held_out(policies, config, tasks, {name: f["start_states"] for name, f in facts.items()})
    header = log_header(policies, config, policy)
    done = read_log(episodes_log, header) if resume else {}
    jobs = build_jobs(policies, config, tasks, done, policy)
    new = run_sweep(jobs, config, EpisodesLog(episodes_log, header, append=resume), progress, initial=len(done))
    per_episode = ordered_records(list(done.values()) + new, policies, config)
    for e in per_episode:
        seen = held_out[e["policy"]]
        e["seen_in_training"] = None if seen is None else bool(seen[e["task"]][e["init_state_index"]])
    ratios = {name: f["data_ratio"] for name, f in facts.items()}
    rows = aggregate(per_episode, list(policies), config.speeds, config.schedulers, ratios, reference_budgets(config))
    for row in rows:  # every figure says what its policy read
        row["inputs"] = policy[row["policy"]]["inputs"]
        row["privileged"] = row["inputs"]["privileged"]
    return {
        "format": RESULTS_FORMAT,
        "version": RESULTS_VERSION,
        "config": header["config"],
        "protocol": protocol(config),
        "results": rows,
        "per_episode": per_episode,
    }


#: Per-step fields of an episode record: kept in the episodes log (the plots and :mod:`tempovla.eval.phases` read
#: them there), left out of the results JSON.
PER_STEP_FIELDS = ("path", "step_speeds", "trace")


def without_per_step(results: dict) -> dict:
    """``results`` with each episode record's :data:`PER_STEP_FIELDS` left out: what the results JSON holds."""
    return {
        **results,
        "per_episode": [{k: v for k, v in e.items() if k not in PER_STEP_FIELDS} for e in results["per_episode"]],
    }


def check_request(
    policies: dict[str, str], config: EvalConfig, episodes_log: str | os.PathLike | None, resume: bool
) -> tuple[tuple[int, ...], dict[str, dict[str, Any]]]:
    """Refuse what cannot be evaluated, before anything runs; returns the evaluated task indices and each policy's
    :func:`~tempovla.eval.jobs.policy_facts` (read once, here)."""
    from tempovla.sim.env import check_suite, n_tasks

    check_suite(config.suite)
    if not policies:
        raise ValueError("no policy run given")
    for name, run in policies.items():
        if is_served(run):
            if config.backend == "ray":
                raise ValueError(
                    f"policy {name!r} is served ({run}): Ray workers elsewhere may not reach it; use --backend process"
                )
        elif not (Path(run) / "config.json").is_file():
            raise ValueError(f"run {str(run)!r} of policy {name!r} has no config.json (is it a tempovla train run?)")
    if resume and episodes_log is None:
        raise ValueError("resume needs an episodes log to resume from")
    facts = {name: policy_facts(run) for name, run in policies.items()}
    check_renderer(facts.values(), config)
    count = n_tasks(config.suite)  # builds LIBERO's benchmark object: once, not per task
    tasks = config.tasks if config.tasks is not None else tuple(range(count))
    for t in tasks:
        if not 0 <= t < count:
            raise ValueError(f"task index {t} is out of range for {config.suite} (0..{count - 1})")
    return tuple(tasks), facts


def check_renderer(facts: Iterable[dict[str, Any]], config: EvalConfig) -> None:
    """Where a policy reads cameras (or a VLM scheduler looks), an offscreen renderer must work here: checked (and
    the GL backend chosen) before the simulator is imported, else one line naming the missing library."""
    from tempovla.eval.jobs import needs_camera
    from tempovla.sim.env import ensure_gl_backend

    if any(needs_camera(f["image_keys"], cond) for f in facts for cond in config.conditions):
        try:
            ensure_gl_backend()
        except RuntimeError as exc:
            raise ValueError(f"the cameras cannot be rendered here: {exc}") from None


def run_sweep(
    jobs: list[EpisodeJob], config: EvalConfig, log: EpisodesLog, progress: bool, *, initial: int
) -> list[dict]:
    """Run the jobs on the configured backend, each record logged as it comes; returns the new records."""
    from tqdm import tqdm

    from tempovla.eval.backends import run_process, run_ray

    total = sum(len(j.episodes) for j in jobs) + initial
    bar = tqdm(total=total, initial=initial, desc=f"eval {config.suite}", unit="ep", disable=not progress)
    new: list[dict] = []

    def on_records(records: list[dict]) -> None:
        log.write(records)
        new.extend(records)
        bar.update(len(records))

    try:
        if jobs and config.backend == "ray":
            run_ray(jobs, config.workers, on_records, address=config.ray_address)
        elif jobs:
            run_process(jobs, config.workers, on_records)
    finally:
        bar.close()
        log.close()
    return new


def ordered_records(records: list[dict], policies: dict[str, Any], config: EvalConfig) -> list[dict]:
    """Per-episode records in table order: policy, condition, task, episode (whatever order they ended in)."""
    names, conditions = list(policies), config.conditions
    return sorted(
        records, key=lambda e: (names.index(e["policy"]), conditions.index(e["condition"]), e["task"], e["episode"])
    )
