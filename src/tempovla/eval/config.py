"""What an evaluation runs (:class:`EvalConfig`) and the protocol it records (:func:`protocol`)."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any

from tempovla.common import check_at_least, format_speed

#: Written into every results JSON and episodes log, so a reader can tell the file and its layout version.
RESULTS_FORMAT = "tempovla.eval"
RESULTS_VERSION = 2
#: Config fields that decide where episodes run or how much of each is kept, not what they give: a resume may change
#: them (the episodes already logged keep the trace they had or had not).
EXECUTION_FIELDS = ("workers", "backend", "ray_address", "trace")
#: Where episodes can run (:mod:`tempovla.eval.backends`).
BACKENDS = ("process", "ray")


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
        obs_names: the observation naming the simulator emits for every policy (``tempovla``, ``libero``,
            ``lerobot``: :mod:`tempovla.data.obs_names`); None: each policy's own, recorded by ``train`` from its data.
        trace: keep every episode's per-step trace in the episodes log, with the task's objects of interest
            (``tempovla phases`` splits it into phases).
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
    obs_names: str | None = None
    trace: bool = False

    def __post_init__(self) -> None:
        from tempovla.data.obs_names import check_obs_names
        from tempovla.sim.controller import controller_preset

        controller_preset(self.controller)
        if self.obs_names is not None:
            check_obs_names(self.obs_names)
        for s in self.speeds:
            if not (s > 0 and math.isfinite(s)):
                raise ValueError(f"commanded speeds must be positive and finite, got {s!r}")
        check_at_least(
            self, episodes_per_task=1, first_episode=0, workers=1, max_steps=1, settle_steps=0, num_inference_steps=1
        )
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

    def budget(self, condition: str, base: int | None = None) -> int:
        """The step budget of a condition's episodes (the one rule, :func:`~tempovla.control.rollout.step_budget`)
        from the 1x budget ``base`` (default :meth:`base_budget`)."""
        from tempovla.control.rollout import step_budget

        kind, _, value = condition.partition(":")
        return step_budget(base or self.base_budget(), float(value) if kind == "fixed" and value else None)


def pace_matched_budget(suite: str, longest_demo: int) -> int:
    """LIBERO's 1x budget rule applied to another dataset: the suite's budget scaled by the longest training demo
    against the longest of LIBERO's own (``MAX_STEPS / LIBERO_LONGEST_DEMO``, 1.03-1.14), so data paced slower than
    LIBERO's human teleoperation gets the same room to finish as LIBERO's demos get.

    Raises:
        ValueError: ``longest_demo`` is not a positive number of steps.
    """
    from tempovla.sim.env import LIBERO_LONGEST_DEMO, MAX_STEPS

    if suite not in MAX_STEPS:
        raise ValueError(f"no LIBERO budget for suite {suite!r}")
    if int(longest_demo) < 1:
        raise ValueError(f"longest_demo must be >= 1 step, got {longest_demo!r}")
    return math.ceil(MAX_STEPS[suite] * int(longest_demo) / LIBERO_LONGEST_DEMO[suite])


def data_budget(suite: str, data: str | os.PathLike) -> tuple[int, int]:
    """``(budget, longest)``: :func:`pace_matched_budget` of a dataset (a file or folder of demonstrations), and the
    length of its longest demonstration."""
    from tempovla.data.episodes import read_episodes

    longest = max(len(ep.actions) for ep in read_episodes(data, load_obs=False))
    return pace_matched_budget(suite, longest), longest


def reference_budgets(config: EvalConfig) -> dict[str, int]:
    """``{condition: budget}`` under LIBERO's own 1x budget for the suite: what a ``--max-steps`` run is compared
    against (a longer run's successes within these budgets are what LIBERO's budget would have given)."""
    from tempovla.sim.env import MAX_STEPS

    return {cond: config.budget(cond, MAX_STEPS[config.suite]) for cond in config.conditions}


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
        "num_inference_steps": config.num_inference_steps,
        "noise_seed": "hash((seed, task, episode)) % 2**31",
        "seed": config.seed,
        "env_seed": ENV_SEED,
        "tempovla_version": __version__,
    }
