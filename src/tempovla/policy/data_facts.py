"""What a run records of its training data when it is trained (``RUN/data_facts.json``): the realised Data Ratio per
training speed and the states its demonstrations started from.

Training knows its data and its seed; an evaluation reads these facts from the run instead of reading and re-timing
the dataset again (which may have moved, or live on another machine). numpy only: no torch here.

``data_facts.json``::

    format, version        "tempovla.policy.data_facts", 1
    data                   the training data path, as given
    episodes               demonstrations read; train_episodes: those trained on (the rest: the run's --holdout)
    retime_mode, seed      the run's re-timing mode and seed, which the Data Ratio was computed with
    data_ratio             [{"speed", "data_ratio"}] per training speed: source frames / re-timed frames of the
                           training demonstrations re-timed once at that speed (tempovla.retime.stats.dataset_stats)
    start_states           [{"suite", "task_index", "states": (N, S)}]: per (suite, task, state width), the state each
                           demonstration read started from (its init_state, recorded before the settle steps, else its
                           states[0]; held-out demonstrations included: a state any of them started from is not
                           a held-out evaluation state). suite "" / task_index -1: the demo did not say.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tempovla.common import write_json_atomic

FILE = "data_facts.json"
FORMAT = "tempovla.policy.data_facts"
VERSION = 1


def start_states(episodes: Sequence[Any]) -> dict[tuple[str, int, int], np.ndarray]:
    """The states demonstrations started from, ``{(suite, task, S): (N, S)}`` float64: a demo's ``init_state``
    (recorded before the settle steps) where it has one, else its ``states[0]``; a demo with neither is left out."""
    groups: dict[tuple[str, int, int], list[np.ndarray]] = {}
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


def data_ratios(
    actions: Sequence[np.ndarray], layout_name: str, speeds: Sequence[float], *, mode: str, seed: int
) -> dict[float, float]:
    """``{speed: realised Data Ratio}`` of demonstrations' actions re-timed once at each speed (``mode``, ``seed``).

    1x is the identity (ratio 1, not computed); the other speeds are re-timed in the given order by one generator of
    ``seed`` (:func:`~tempovla.retime.stats.dataset_stats`, as ``tempovla stats`` does), so a speed's estimate
    depends on the speeds before it: the same speeds in the same order give the same figures.
    """
    from tempovla.retime import ActionLayout
    from tempovla.retime.stats import dataset_stats

    others = [float(s) for s in speeds if s != 1.0]
    out = {float(s): 1.0 for s in speeds if s == 1.0}
    if others:
        layout = ActionLayout.preset(layout_name)
        stats = dataset_stats(list(actions), layout, others, mode=mode, seed=seed, tempo=False)
        out.update({float(row["speed"]): float(row["data_ratio"]) for row in stats["speeds"]})
    return {float(s): out[float(s)] for s in speeds}


def write_data_facts(
    run: str | os.PathLike, episodes: Sequence[Any], train_actions: Sequence[np.ndarray], cfg: Any
) -> Path:
    """Write ``RUN/data_facts.json`` atomically.

    Args:
        run: the run directory.
        episodes: every demonstration the run read (``tempovla.data.Episode``).
        train_actions: the ``(T, D)`` actions of those it trains on (after the holdout split).
        cfg: the run's :class:`~tempovla.policy.config.TrainConfig`.
    """
    ratios = data_ratios(train_actions, cfg.layout, cfg.speeds, mode=cfg.retime_mode, seed=cfg.seed)
    facts = {
        "format": FORMAT,
        "version": VERSION,
        "data": cfg.data,
        "episodes": len(episodes),
        "train_episodes": len(train_actions),
        "retime_mode": cfg.retime_mode,
        "seed": cfg.seed,
        "data_ratio": [{"speed": s, "data_ratio": r} for s, r in ratios.items()],
        "start_states": [
            {"suite": suite, "task_index": task, "states": states.tolist()}
            for (suite, task, _), states in start_states(episodes).items()
        ],
    }
    path = Path(run) / FILE
    write_json_atomic(path, facts)
    return path


def read_data_facts(run: str | os.PathLike) -> dict[str, Any] | None:
    """A run's recorded facts, ``{"data_ratio": {speed: ratio}, "start_states": {(suite, task, S): (N, S)}}``; None
    for a run trained before they were recorded (no ``data_facts.json``). A corrupt or foreign file raises
    ``ValueError`` naming it."""
    path = Path(run) / FILE
    if not path.is_file():
        return None
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: truncated or corrupt JSON ({exc.msg} at line {exc.lineno})") from None
    if raw.get("format") != FORMAT or raw.get("version") != VERSION:
        raise ValueError(
            f"{path}: format {raw.get('format')!r} version {raw.get('version')!r}, this tempovla reads "
            f"{FORMAT!r} version {VERSION}"
        )
    starts = {}
    for group in raw["start_states"]:
        states = np.asarray(group["states"], dtype=np.float64)
        starts[(str(group["suite"]), int(group["task_index"]), states.shape[1])] = states
    return {
        "data_ratio": {float(row["speed"]): float(row["data_ratio"]) for row in raw["data_ratio"]},
        "start_states": starts,
    }
