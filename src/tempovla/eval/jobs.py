"""The jobs of a sweep: what each policy is evaluated under, and one :class:`EpisodeJob` per (task, policy,
condition).

A job carries everything a worker needs to run its episodes (:class:`~tempovla.eval.backends.EpisodeWorker`), so it
can travel to another process or machine as it is (it pickles).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tempovla.common import format_speed
from tempovla.data.obs_names import policy_inputs
from tempovla.eval.config import EvalConfig
from tempovla.policy.adapter import is_served
from tempovla.sim.goal_state import owner


@dataclass(frozen=True)
class EpisodeJob:
    """The episodes of one (task, policy, condition) and everything a worker needs to run them."""

    policy: str  #: the policy's name in the sweep (its rows' label)
    run: str  #: where the worker loads it: a run folder, or ``ws://HOST:PORT`` for a served policy
    suite: str
    task: int
    condition: str  #: ``fixed:<speed>`` or a scheduler spec (:func:`~tempovla.control.schedulers.make_scheduler`)
    episodes: tuple[int, ...]  #: episode indices; episode ``e`` starts from the suite's fixed state ``e mod 50``
    budget: int  #: the episode's step cap, decided once by the evaluator's budget rule
    # the sweep's settings (:class:`~tempovla.eval.config.EvalConfig` holds their defaults)
    seed: int  #: with task and episode, the policy's noise seed (:func:`episode_seed`)
    execute_steps: int  #: actions executed per chunk
    settle_steps: int  #: no-op steps after the initial state is set
    num_inference_steps: int  #: flow-matching steps per chunk
    images: bool = False  #: render the cameras (an image policy or a VLM scheduler looks)
    camera_size: int | None = None  #: the policy's camera side (None: LIBERO's 128)
    out_of_range: str | None = None  #: the speed-range rule (:func:`speed_rule`; None: the run's own)
    object_keys: tuple[str, ...] = ()  #: the objects the phase scheduler watches and the trace keeps
    trace: bool = False  #: keep the per-step trace (:class:`~tempovla.control.rollout.RolloutConfig`)
    vlm_options: dict[str, Any] = field(default_factory=dict)  #: options of a VLM scheduler
    controller: str = "default"  #: the controller preset (:mod:`tempovla.sim.controller`)
    obs_names: str = "tempovla"  #: the observation naming the policy was trained on
    run_label: str = ""  #: the run as the records name it (the run folder before a Ray node unpacked it)

    def __post_init__(self) -> None:
        object.__setattr__(self, "episodes", tuple(int(e) for e in self.episodes))
        object.__setattr__(self, "object_keys", tuple(self.object_keys))
        if not self.run_label:
            object.__setattr__(self, "run_label", self.run)

    def with_episodes(self, episodes: Sequence[int]) -> EpisodeJob:
        """This job for other episodes only."""
        return dataclasses.replace(self, episodes=tuple(episodes))


def episode_seed(seed: int, task: int, episode: int) -> int:
    """The policy's noise seed of one episode (tuples of ints hash the same in every process and run)."""
    return hash((seed, task, episode)) % (2**31)


def episode_key(policy: str, condition: str, task: int, episode: int, seed: int) -> tuple:
    """What identifies an episode of a sweep (the resume log's key)."""
    return policy, condition, int(task), int(episode), int(seed)


def needs_camera(image_keys: Sequence[str], condition: str) -> bool:
    """Whether a job renders the cameras: only when someone looks, an image policy or a VLM scheduler (rendering
    costs a factor of about 10 in simulator speed on CPU)."""
    return bool(image_keys) or condition.partition(":")[0] == "vlm"


def object_keys_of(suite: str, task: int) -> list[str]:
    """Position keys of the task's objects of interest (for the phase scheduler), as the observation has them."""
    from tempovla.sim.env import make_env

    with make_env(suite, task) as env:
        names = list(getattr(env.raw, "obj_of_interest", []) or [])
        movable = set(env.raw.objects_dict)
    return observed_object_keys(names, movable)


def observed_object_keys(names: Sequence[str], movable: Collection[str]) -> list[str]:
    """The ``<object>_pos`` keys the simulator emits for a task's objects of interest: a movable object's own, a
    region's owner's when the owner is movable (``basket_1_contain_region``: ``basket_1_pos``). A fixture's region
    (a drawer, a stove) has no position key; it is left out, and a task with none left watches every object (the
    phase scheduler's default): asking for a key the observation lacks failed every chunk of libero_goal's drawer
    and stove tasks, which then ran at the fallback speed throughout."""
    keys: list[str] = []
    for name in names:
        base = name if name in movable else owner(name)
        if base in movable and f"{base}_pos" not in keys:
            keys.append(f"{base}_pos")
    return keys


def policy_facts(run: str | os.PathLike) -> dict[str, Any]:
    """What the evaluator needs to know of a policy: ``training_speeds``, ``image_keys``, ``inputs`` (what it reads:
    :func:`~tempovla.data.obs_names.policy_inputs`), ``image_size``,
    ``speed_range``, ``out_of_range``, ``obs_names`` (the observation naming it was trained on) and, for a served
    policy, ``checkpoint`` (the fingerprint of its weights), from a
    run's config or, for a served policy (``ws://HOST:PORT``), from the metadata its server reports."""
    from tempovla.policy.adapter import served_metadata

    if is_served(run):
        meta = served_metadata(str(run))
        missing = [k for k in ("training_speeds", "image_keys", "speed_range") if k not in meta]
        if missing:
            raise ValueError(f"the server at {run} does not report {missing[0]!r} (an older tempovla serve?)")
        naming = meta.get("obs_names") or "tempovla"
        return {
            "training_speeds": tuple(meta["training_speeds"]),
            "image_keys": tuple(meta["image_keys"]),
            "inputs": policy_inputs(meta["image_keys"], [k for k, _ in meta.get("state_keys") or ()], naming),
            "image_size": meta.get("image_size"),
            "speed_range": tuple(meta["speed_range"]),
            "out_of_range": meta.get("out_of_range", "error"),
            "checkpoint": meta.get("checkpoint") or f"served:{meta.get('run')}",
            "obs_names": naming,
        }
    from tempovla.policy.train import run_config

    mcfg, tcfg = run_config(Path(run))
    return {
        "training_speeds": tuple(tcfg.speeds),
        "image_keys": tuple(mcfg.image_keys),
        "inputs": policy_inputs(mcfg.image_keys, mcfg.state_keys, mcfg.obs_names),
        "image_size": mcfg.image_size or None,  # None: LIBERO's 128
        "speed_range": mcfg.speed_range,
        "out_of_range": mcfg.out_of_range,
        "checkpoint": None,  # the log header fingerprints a run's weights itself (when it is written)
        "obs_names": mcfg.obs_names,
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


def build_jobs(
    policies: dict[str, str],
    config: EvalConfig,
    tasks: Sequence[int],
    done: dict[tuple, dict] | None = None,
    facts: dict[str, dict[str, Any]] | None = None,
) -> list[EpisodeJob]:
    """The jobs of a sweep, one per (task, policy, condition), each with the episodes not yet ``done``; in task order,
    so that a worker keeps its simulator across the policies and conditions of one task."""
    done = done or {}
    facts = facts or {name: policy_facts(run) for name, run in policies.items()}
    watched = config.schedulers or config.trace
    object_keys = {t: object_keys_of(config.suite, t) if watched else [] for t in tasks}
    episodes = list(range(config.first_episode, config.first_episode + config.episodes_per_task))
    run_conditions = {name: policy_conditions(run, config, facts[name]) for name, run in policies.items()}
    out_of_range = {name: speed_rule(name, facts[name], config, run_conditions[name]) for name in policies}
    jobs = []
    for task in tasks:
        for name, run in policies.items():
            for cond in run_conditions[name]:
                todo = [ep for ep in episodes if episode_key(name, cond, task, ep, config.seed) not in done]
                if todo:
                    jobs.append(
                        EpisodeJob(
                            policy=name,
                            run=str(run),
                            suite=config.suite,
                            task=task,
                            condition=cond,
                            episodes=todo,
                            budget=config.budget(cond),
                            seed=config.seed,
                            execute_steps=config.execute_steps,
                            settle_steps=config.settle_steps,
                            images=needs_camera(facts[name]["image_keys"], cond),
                            camera_size=facts[name]["image_size"],
                            num_inference_steps=config.num_inference_steps,
                            out_of_range=out_of_range[name],
                            object_keys=object_keys[task],
                            trace=config.trace,
                            vlm_options=dict(config.vlm_options),
                            controller=config.controller,
                            obs_names=config.obs_names or facts[name].get("obs_names", "tempovla"),
                        )
                    )
    return jobs


def speed_rule(name: str, facts: dict[str, Any], config: EvalConfig, conditions: Sequence[str]) -> str | None:
    """The speed-range rule a policy's jobs run under: ``"clamp"`` for a single-speed baseline told to run at other
    speeds (it has no speed input to follow: it runs at its own), else None (the run's own rule). A fixed speed
    outside the range of a run that refuses such speeds is an error here, before any episode runs."""
    lo, hi = facts["speed_range"]
    if config.single_speed_everywhere and lo == hi:
        return "clamp"
    outside = [s for s in config.speeds if f"fixed:{format_speed(s)}" in conditions and not lo <= s <= hi]
    if outside and facts["out_of_range"] == "error":
        raise ValueError(
            f"speed {outside[0]:g} is outside the training range [{lo:g}, {hi:g}] of policy {name!r}; drop it "
            "(the run refuses it: it was trained with out_of_range 'error')"
        )
    return None
