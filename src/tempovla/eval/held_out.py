"""What an evaluation knows of each policy's training data: the realised Data Ratio per speed, and which of the
evaluated initial states a training demonstration started from (the held-out check).

Both come from the run's ``data_facts.json``, written by ``tempovla train`` (:mod:`tempovla.policy.data_facts`). A
run trained before that file existed is evaluated with a one-line warning, its data read and re-timed here as
before (every demonstration in its data folder, seed 0), or, when the data cannot be read here, with both unknown.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tempovla.eval.config import EvalConfig
from tempovla.policy.adapter import is_served


def training_facts(run: str | os.PathLike, speeds: Sequence[float]) -> dict[str, Any]:
    """``{"data_ratio": {speed: ratio | None}, "start_states": {(suite, task, S): (N, S)} | None}`` of one policy.

    A run's recorded facts (its training speeds, its training split, its seed); a served policy's are not known here
    (None everywhere). ``speeds``: the evaluated fixed speeds, for the fallback of an older run.
    """
    from tempovla.policy.data_facts import read_data_facts

    if is_served(run):
        return {"data_ratio": dict.fromkeys(speeds), "start_states": None}
    facts = read_data_facts(run)
    if facts is not None:
        return facts
    return _facts_from_dataset(run, speeds)


def _facts_from_dataset(run: str | os.PathLike, speeds: Sequence[float]) -> dict[str, Any]:
    """An older run's facts, from its dataset read again (None: it cannot be read here)."""
    from tempovla.data import read_episodes
    from tempovla.policy.data_facts import data_ratios, start_states
    from tempovla.policy.train import run_config

    _, tcfg = run_config(Path(run))
    print(
        f"warning: {run} records no training-data facts (trained before data_facts.json): re-reading its data "
        f"{tcfg.data} for the Data Ratio (seed 0) and the held-out check",
        file=sys.stderr,
    )
    try:
        episodes = read_episodes(tcfg.data, load_obs=False)
    except (ValueError, OSError):
        return {"data_ratio": dict.fromkeys(speeds), "start_states": None}
    ratios = data_ratios([e.actions for e in episodes], tcfg.layout, speeds, mode=tcfg.retime_mode, seed=0)
    return {"data_ratio": ratios, "start_states": start_states(episodes)}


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


def check_held_out(
    policies: dict[str, str],
    config: EvalConfig,
    tasks: Sequence[int],
    starts: dict[str, dict[tuple[str, int, int], np.ndarray] | None],
) -> dict[str, dict[int, np.ndarray] | None]:
    """Per policy and task, which of the task's fixed initial states its training demonstrations started from
    (None: not known here); the evaluated ones among them are printed as a warning on stderr.

    Args:
        policies: name -> run or served URL.
        config: the evaluation.
        tasks: the evaluated tasks.
        starts: each policy's training start states (``training_facts(...)["start_states"]``).
    """
    from tempovla.sim.env import init_states

    states = {t: init_states(config.suite, t) for t in tasks}
    episodes = range(config.first_episode, config.first_episode + config.episodes_per_task)
    out: dict[str, dict[int, np.ndarray] | None] = {}
    for name, run in policies.items():
        train = starts[name]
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
