"""Evaluate trained policies across commanded speeds and schedulers: the paper's Tables 2, 3 and 6.

The protocol, recorded in every results JSON (``protocol``):

* **initial states**: episode ``i`` of a task starts from LIBERO's fixed initial state ``i`` (the 50 per task that
  openpi and LeRobot evaluate on); ``tempovla generate`` records demonstrations from fresh placements, so these states
  are held out by construction. Each policy's training data is checked against the evaluated states: an episode whose
  initial state a demonstration started from is flagged (``seen_in_training``), counted per row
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
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tempovla.common import format_speed, json_default
from tempovla.eval.backends import BACKENDS, TorchChunkPolicy, episode_seed, is_served  # noqa: F401 - re-exported
from tempovla.eval.metrics import aggregate, time_at_speed  # noqa: F401 - re-exported

#: Written into every results JSON, so a reader can tell the file and its layout version.
RESULTS_FORMAT = "tempovla.eval"
RESULTS_VERSION = 2
#: The first line of an episodes log.
LOG_FORMAT = "tempovla.eval.episodes"
#: Config fields that decide where episodes run, not what they give: a resume may change them.
EXECUTION_FIELDS = ("workers", "backend", "ray_address")


@dataclass(frozen=True)
class EvalConfig:
    """What to evaluate.

    Args:
        suite: LIBERO suite.
        speeds: fixed commanded speeds (each a row).
        schedulers: scheduler specs evaluated as "dynamic" rows (e.g. ``("phase",)``).
        episodes_per_task: episodes per task, on the suite's fixed initial states ``first_episode ..
            first_episode + N - 1`` (past the suite's 50 states the episodes wrap around).
        first_episode: the first fixed initial state. Demonstrations from ``tempovla generate`` start from fresh
            placements, so every fixed state is held out; data generated with ``--init-states fixed`` (or before the
            held-out protocol) used states ``0 .. D-1`` and up: the overlap check reports them.
        tasks: task indices (default: all of the suite's tasks).
        execute_steps: actions executed per chunk (k).
        max_steps: step budget B at 1x (default: the suite's LIBERO budget); a fixed speed s < 1 gets ``ceil(B / s)``.
        workers: worker processes (``process`` backend) or local Ray CPUs (``ray`` backend without an address).
        seed: seeds the policy's sampling noise (per episode: seed, task, episode).
        num_inference_steps: Euler steps of the flow-matching sampler.
        controller: execution-side controller preset (``tempovla.sim.controller``), reported in the results.
        single_speed_everywhere: also run single-speed policies (the baseline, trained on one speed) at the other
            speeds and schedulers. Off by default: such a policy has no speed input to follow, so, as in the paper's
            Table 3, it is evaluated at its training speed only.
        settle_steps: LIBERO's no-op settle steps before the first policy step (the protocol: 10).
        backend: ``"process"`` (worker processes on this machine) or ``"ray"`` (extra ``[ray]``).
        ray_address: an existing Ray cluster to join (``ray`` backend); None starts a local one.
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
    settle_steps: int = 10
    backend: str = "process"
    ray_address: str | None = None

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
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if self.settle_steps < 0:
            raise ValueError(f"settle_steps must be >= 0, got {self.settle_steps}")
        if self.backend not in BACKENDS:
            raise ValueError(f"unknown backend {self.backend!r}; backends: {', '.join(BACKENDS)}")
        if self.ray_address and self.backend != "ray":
            raise ValueError(f"ray_address {self.ray_address!r} needs backend 'ray', not {self.backend!r}")
        if not self.speeds and not self.schedulers:
            raise ValueError("nothing to evaluate: give at least one speed or scheduler")
        seen: set[str] = set()
        for cond in self.conditions:
            if cond in seen:
                raise ValueError(f"condition {cond!r} is given twice (as a speed and as a scheduler?); give it once")
            seen.add(cond)

    @property
    def conditions(self) -> list[str]:
        """Every condition, in table order: ``fixed:<s>`` per speed, then the scheduler specs."""
        return [f"fixed:{format_speed(s)}" for s in self.speeds] + list(self.schedulers)

    def base_budget(self) -> int:
        """B, the step budget at 1x."""
        from tempovla.sim.env import MAX_STEPS

        return self.max_steps or MAX_STEPS[self.suite]

    def budget(self, condition: str) -> int:
        """The step budget of a condition's episodes (the one rule, :func:`~tempovla.control.rollout.step_budget`)."""
        from tempovla.control.rollout import step_budget

        kind, _, value = condition.partition(":")
        return step_budget(self.base_budget(), float(value) if kind == "fixed" and value else None)


def needs_camera(image_keys: Sequence[str], condition: str) -> bool:
    """Whether a job renders the cameras: only when someone looks, an image policy or a VLM scheduler (rendering
    costs a factor of about 10 in simulator speed on CPU)."""
    return bool(image_keys) or condition.partition(":")[0] == "vlm"


def object_keys_of(suite: str, task: int) -> list[str]:
    """Position keys of the task's objects of interest (for the phase scheduler)."""
    from tempovla.sim.env import make_env

    with make_env(suite, task) as env:
        names = list(getattr(env.raw, "obj_of_interest", []) or [])
    return [f"{n}_pos" for n in names]


# ------------------------------------------------------------------------------------------- training-data facts
def training_episodes(run: str | os.PathLike) -> list | None:
    """The run's training demonstrations (actions and states, no observations), or None when its data cannot be read
    here (moved, or on another machine). Read once per evaluation: the held-out check and the Data Ratio use it."""
    from tempovla.data import read_episodes
    from tempovla.policy.train import run_config

    _, tcfg = run_config(Path(run))
    try:
        return read_episodes(tcfg.data, load_obs=False)
    except (ValueError, OSError):
        return None


def data_ratio_of_run(
    run: str | os.PathLike, speeds: Sequence[float], episodes: list | None = None
) -> dict[float, float | None]:
    """The realised VSTA Data Ratio of each speed on the run's own training data (its re-timing mode and seed);
    ``episodes``: that data, if already read (:func:`training_episodes`)."""
    from tempovla.policy.train import run_config
    from tempovla.retime import ActionLayout
    from tempovla.retime.stats import dataset_stats

    _, tcfg = run_config(Path(run))
    episodes = training_episodes(run) if episodes is None else episodes
    if episodes is None:
        return dict.fromkeys(speeds)
    layout = ActionLayout.preset(tcfg.layout)
    stats = dataset_stats(
        [e.actions for e in episodes], layout, list(speeds), mode=tcfg.retime_mode, seed=0, tempo=False
    )
    return {row["speed"]: row["data_ratio"] for row in stats["speeds"]}


def training_start_states(
    run: str | os.PathLike, episodes: list | None = None
) -> dict[tuple[str, int, int], np.ndarray] | None:
    """The states the run's training demonstrations started from, ``{(suite, task, S): (N, S)}``: a demo's
    ``init_state`` (recorded before the settle steps) where it has one, else its ``states[0]``. None when the data
    cannot be read here (moved, or on another machine): the overlap is then unknown, not zero. ``episodes``: that
    data, if already read (:func:`training_episodes`)."""
    episodes = training_episodes(run) if episodes is None else episodes
    if episodes is None:
        return None
    groups: dict[tuple[str, int], list[np.ndarray]] = {}
    for ep in episodes:
        if "init_state" in ep.attrs:
            start = np.asarray(ep.attrs["init_state"], dtype=np.float64)
        elif ep.states is not None and len(ep.states):
            start = np.asarray(ep.states[0], dtype=np.float64)
        else:
            continue
        # grouped by state width too: a folder may mix files of other robots or scenes, none of them dropped
        key = (str(ep.attrs.get("suite", "")), int(ep.attrs.get("task_index", -1)), len(start))
        groups.setdefault(key, []).append(start)
    return {k: np.stack(v) for k, v in groups.items()}


def seen_states(
    train: dict[tuple[str, int, int], np.ndarray], suite: str, task: int, states: np.ndarray, atol: float = 1e-6
) -> np.ndarray:
    """Which rows of ``states`` (a task's fixed initial states) a training demonstration started from, ``(N,)`` bool.
    Demos without a suite / task attribute are compared with every task."""
    seen = np.zeros(len(states), dtype=bool)
    for (s, t, _), starts in train.items():
        if (s and s != suite) or (t >= 0 and t != task) or starts.shape[1] != states.shape[1]:
            continue
        diff = np.abs(states[:, None, :] - starts[None, :, :]).max(axis=2)
        seen |= (diff <= atol).any(axis=1)
    return seen


# ----------------------------------------------------------------------------------------------------------- driver
def policy_facts(run: str | os.PathLike) -> dict[str, Any]:
    """What the evaluator needs to know of a policy: ``training_speeds``, ``image_keys``, ``image_size``,
    ``speed_range``, ``out_of_range`` and, for a served policy, ``checkpoint`` (the fingerprint of its weights), from a
    run's config or, for a served policy (``ws://HOST:PORT``), from the metadata its server reports."""
    from tempovla.eval.backends import served_metadata

    if is_served(run):
        meta = served_metadata(str(run))
        missing = [k for k in ("training_speeds", "image_keys", "speed_range") if k not in meta]
        if missing:
            raise ValueError(f"the server at {run} does not report {missing[0]!r} (an older tempovla serve?)")
        return {
            "training_speeds": tuple(meta["training_speeds"]),
            "image_keys": tuple(meta["image_keys"]),
            "image_size": meta.get("image_size"),
            "speed_range": tuple(meta["speed_range"]),
            "out_of_range": meta.get("out_of_range", "error"),
            "checkpoint": meta.get("checkpoint") or f"served:{meta.get('run')}",
        }
    from tempovla.policy.train import run_config

    mcfg, tcfg = run_config(Path(run))
    return {
        "training_speeds": tuple(tcfg.speeds),
        "image_keys": tuple(mcfg.image_keys),
        "image_size": None,
        "speed_range": mcfg.speed_range,
        "out_of_range": mcfg.out_of_range,
        "checkpoint": None,  # the log header fingerprints a run's weights itself (when it is written)
    }


def policy_conditions(run: str | os.PathLike, config: EvalConfig, facts: dict[str, Any] | None = None) -> list[str]:
    """The conditions one run is evaluated under: all of them, or a single-speed policy's own training speed only."""
    conditions = config.conditions
    speeds = (facts or policy_facts(run))["training_speeds"]
    if config.single_speed_everywhere or len(speeds) > 1:
        return conditions
    speed = format_speed(speeds[0])
    own = f"fixed:{speed}"
    if own not in conditions:
        raise ValueError(
            f"run {str(run)!r} was trained on speed {speed} only and that speed is not among the evaluated "
            f"ones ({', '.join(conditions)}); add it, or pass single_speed_everywhere (--single-speed-everywhere)"
        )
    return [own]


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
    count = n_tasks(config.suite)  # builds LIBERO's benchmark object: once, not per task
    tasks = config.tasks if config.tasks is not None else tuple(range(count))
    for t in tasks:
        if not 0 <= t < count:
            raise ValueError(f"task index {t} is out of range for {config.suite} (0..{count - 1})")
    # what the training data tells, read once and before the sweep: a leaky evaluation is warned about first
    others = [s for s in config.speeds if s != 1.0]
    starts: dict[str, dict | None] = {}
    ratios: dict[str, dict[float, float | None]] = {}
    for name, run in policies.items():
        episodes = None if is_served(run) else training_episodes(run)
        starts[name] = None if episodes is None else training_start_states(run, episodes)
        ratios[name] = dict.fromkeys(others) if episodes is None else data_ratio_of_run(run, others, episodes)
    held_out = check_held_out(policies, config, tasks, starts)
    facts = {name: policy_facts(run) for name, run in policies.items()}
    header = log_header(policies, config, facts)
    done = read_log(episodes_log, header) if resume else {}
    jobs = build_jobs(policies, config, tasks, done, facts)
    total = sum(len(j["episodes"]) for j in jobs) + len(done)
    from tqdm import tqdm

    bar = tqdm(total=total, initial=len(done), desc=f"eval {config.suite}", unit="ep", disable=not progress)
    new: list[dict] = []
    log = _open_log(episodes_log, header, append=resume)
    try:

        def on_records(records: list[dict]) -> None:
            for rec in records:
                if log is not None:
                    log.write(json.dumps(rec, default=json_default) + "\n")
                    log.flush()
                new.append(rec)
            bar.update(len(records))

        if jobs:
            from tempovla.eval.backends import run_process, run_ray

            if config.backend == "ray":
                run_ray(jobs, config.workers, on_records, address=config.ray_address)
            else:
                run_process(jobs, config.workers, on_records)
    finally:
        bar.close()
        if log is not None:
            log.close()
    conditions = config.conditions
    per_episode = list(done.values()) + new
    per_episode.sort(
        key=lambda e: (list(policies).index(e["policy"]), conditions.index(e["condition"]), e["task"], e["episode"])
    )
    for e in per_episode:
        seen = held_out[e["policy"]]
        e["seen_in_training"] = None if seen is None else bool(seen[e["task"]][e["init_state_index"]])
    rows = aggregate(per_episode, list(policies), config.speeds, config.schedulers, ratios)
    return {
        "format": RESULTS_FORMAT,
        "version": RESULTS_VERSION,
        "config": header["config"],
        "protocol": protocol(config),
        "results": rows,
        "per_episode": per_episode,
    }


def check_held_out(
    policies: dict[str, str],
    config: EvalConfig,
    tasks: Sequence[int],
    starts: dict[str, dict | None] | None = None,
) -> dict[str, dict[int, np.ndarray] | None]:
    """Per policy and task, which of the task's fixed initial states its training demonstrations started from
    (None: the data cannot be read here); the evaluated ones among them are printed as a warning on stderr.
    ``starts``: each policy's :func:`training_start_states`, if already known."""
    from tempovla.sim.env import init_states

    states = {t: init_states(config.suite, t) for t in tasks}
    episodes = range(config.first_episode, config.first_episode + config.episodes_per_task)
    out: dict[str, dict[int, np.ndarray] | None] = {}
    for name, run in policies.items():
        if starts is not None:
            train = starts[name]
        else:
            train = None if is_served(run) else training_start_states(run)
        if train is None:
            out[name] = None
            why = "is served (not known here)" if is_served(run) else "could not be read"
            print(f"warning: the training data of {name!r} {why}; held-out status unknown", file=sys.stderr)
            continue
        out[name] = {t: seen_states(train, config.suite, t, states[t]) for t in tasks}
        where = sorted(
            {(t, ep % len(states[t])) for t in tasks for ep in episodes if out[name][t][ep % len(states[t])]}
        )
        if where:
            listed = ", ".join(f"task {t} state {i}" for t, i in where[:8]) + (" ..." if len(where) > 8 else "")
            print(
                f"warning: {len(where)} of the evaluated initial states of {name!r} are states its training "
                f"demonstrations started from ({listed}): those episodes are not held out",
                file=sys.stderr,
            )
    return out


def protocol(config: EvalConfig) -> dict[str, Any]:
    """The evaluation protocol, as the results JSON records it (what another evaluator needs to compare with it)."""
    from tempovla import __version__
    from tempovla.control.rollout import BUDGET_RULE
    from tempovla.sim.env import ENV_SEED, SETTLE_ACTION

    return {
        "initial_states": f"LIBERO's fixed initial states {config.first_episode}.."
        f"{config.first_episode + config.episodes_per_task - 1} of each task (mod 50); per episode: init_state_index",
        "settle_steps": config.settle_steps,
        "settle_action": list(SETTLE_ACTION),
        "settle_counted_in_steps": False,
        "budget_1x": config.base_budget(),
        "budget_rule": BUDGET_RULE,
        "budgets": {cond: config.budget(cond) for cond in config.conditions},
        "execute_steps": config.execute_steps,
        "noise_seed": "hash((seed, task, episode)) % 2**31",
        "seed": config.seed,
        "env_seed": ENV_SEED,
        "tempovla_version": __version__,
    }


# ------------------------------------------------------------------------------------------------------------ jobs
def build_jobs(
    policies: dict[str, str],
    config: EvalConfig,
    tasks: Sequence[int],
    done: dict[tuple, dict] | None = None,
    facts: dict[str, dict[str, Any]] | None = None,
) -> list[dict]:
    """The jobs of a sweep, one per (task, policy, condition), each with the episodes not yet ``done``; in task order,
    so that a worker keeps its simulator across the policies and conditions of one task."""
    done = done or {}
    facts = facts or {name: policy_facts(run) for name, run in policies.items()}
    object_keys = {t: object_keys_of(config.suite, t) for t in tasks} if config.schedulers else {t: [] for t in tasks}
    episodes = list(range(config.first_episode, config.first_episode + config.episodes_per_task))
    run_conditions = {name: policy_conditions(run, config, facts[name]) for name, run in policies.items()}
    image_keys = {name: f["image_keys"] for name, f in facts.items()}
    out_of_range = {}
    for name, f in facts.items():
        lo, hi = f["speed_range"]
        if config.single_speed_everywhere and lo == hi:
            # a baseline told to run at other speeds has no speed input to follow: it runs at its own speed
            out_of_range[name] = "clamp"
            continue
        out_of_range[name] = None
        outside = [s for s in config.speeds if f"fixed:{s:g}" in run_conditions[name] and not lo <= s <= hi]
        if outside and f["out_of_range"] == "error":
            raise ValueError(
                f"speed {outside[0]:g} is outside the training range [{lo:g}, {hi:g}] of policy {name!r}; drop it "
                "(the run refuses it: it was trained with out_of_range 'error')"
            )
    jobs = []
    for task in tasks:
        for name, run in policies.items():
            for cond in run_conditions[name]:
                todo = [ep for ep in episodes if episode_key(name, cond, task, ep, config.seed) not in done]
                if not todo:
                    continue
                jobs.append(
                    {
                        "policy": name,
                        "run": str(run),
                        "run_label": str(run),
                        "suite": config.suite,
                        "task": task,
                        "condition": cond,
                        "episodes": todo,
                        "execute_steps": config.execute_steps,
                        "budget": config.budget(cond),
                        "settle_steps": config.settle_steps,
                        "seed": config.seed,
                        "images": needs_camera(image_keys[name], cond),
                        "camera_size": facts[name]["image_size"],
                        "num_inference_steps": config.num_inference_steps,
                        "out_of_range": out_of_range[name],
                        "object_keys": object_keys[task],
                        "vlm_options": dict(config.vlm_options),
                        "controller": config.controller,
                    }
                )
    return jobs


def episode_key(policy: str, condition: str, task: int, episode: int, seed: int) -> tuple:
    """What identifies an episode of a sweep (the resume log's key)."""
    return policy, condition, int(task), int(episode), int(seed)


# ------------------------------------------------------------------------------------------------ the episodes log
def log_header(
    policies: dict[str, str], config: EvalConfig, facts: dict[str, dict[str, Any]] | None = None
) -> dict[str, Any]:
    """The first line of an episodes log: everything that decides the episodes' results."""
    config_dict = {**asdict(config), "policies": {k: str(v) for k, v in policies.items()}}
    facts = facts or {name: policy_facts(run) for name, run in policies.items()}
    config_dict["checkpoints"] = {k: facts[k]["checkpoint"] or checkpoint_fingerprint(v) for k, v in policies.items()}
    return {"format": LOG_FORMAT, "version": RESULTS_VERSION, "config": json.loads(json.dumps(config_dict))}


def checkpoint_fingerprint(run: str | os.PathLike) -> str:
    """``<checkpoint>:<sha256 of its weights, 16 hex>`` of a run's latest checkpoint: a retrained run is another
    policy, and its episodes must not be resumed into the old one's."""
    import hashlib

    from tempovla.policy.train import checkpoints

    ckpts = checkpoints(Path(run))
    if not ckpts:
        raise ValueError(f"{run}: no checkpoint to evaluate")
    digest = hashlib.sha256((ckpts[-1] / "model.safetensors").read_bytes()).hexdigest()[:16]
    return f"{ckpts[-1].name}:{digest}"


def read_log(path: str | os.PathLike, header: dict[str, Any]) -> dict[tuple, dict]:
    """The finished episodes of a log written under ``header``'s configuration, by :func:`episode_key`.

    A missing or empty log is no episode; a torn last line (the process was killed while writing it) is dropped; a
    log of another configuration raises ``ValueError`` naming the first differing field.
    """
    path = Path(path)
    if not path.is_file() or path.stat().st_size == 0:
        return {}
    lines = path.read_text().splitlines()
    try:
        saved = json.loads(lines[0])
    except json.JSONDecodeError:
        raise ValueError(f"{path}: the first line is not a JSON header; not an episodes log") from None
    if saved.get("format") != LOG_FORMAT:
        raise ValueError(f"{path}: not a tempovla episodes log (format {saved.get('format')!r})")
    if saved.get("version") != header["version"]:
        raise ValueError(
            f"{path}: episodes log version {saved.get('version')!r}, this tempovla writes {header['version']}"
        )
    old, new = saved["config"], header["config"]
    for key in sorted(set(old) | set(new)):
        if key not in EXECUTION_FIELDS and old.get(key) != new.get(key):
            raise ValueError(
                f"cannot resume {path}: it was written with {key}={old.get(key)!r}, this run has {key}={new.get(key)!r}"
            )
    done: dict[tuple, dict] = {}
    for i, line in enumerate(lines[1:], start=2):
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines):
                break  # torn by a kill mid-write: that episode runs again
            raise ValueError(f"{path}: line {i} is not JSON") from None
        done[episode_key(rec["policy"], rec["condition"], rec["task"], rec["episode"], rec["seed"])] = rec
    return done


def _open_log(path: str | os.PathLike | None, header: dict[str, Any], *, append: bool):
    if path is None:
        return None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if append and path.is_file() and path.stat().st_size > 0:
        text = path.read_bytes()
        if not text.endswith(b"\n"):  # a torn last line (killed mid-write): cut it, its episode runs again
            with path.open("r+b") as f:
                f.truncate(text.rfind(b"\n") + 1)
        return path.open("a")
    f = path.open("w")
    f.write(json.dumps(header) + "\n")
    f.flush()
    return f
