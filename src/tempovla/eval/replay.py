"""Open-loop replay of re-timed demonstrations (``tempovla replay``; paper Table 1 and the controller gap of Table 6).

For every demonstration and every speed s: re-time the actions with the core (:func:`tempovla.retime.retime`), reset
the simulator to where the demonstration started (:func:`start_of`: its ``init_state`` and LIBERO's settle steps when
it was recorded after them, else ``states[0]``), execute the re-timed actions open-loop, then hold still until the
task succeeds or the step budget ``ceil(MAX_STEPS[suite] / s)`` is spent. Reported per speed:

* ``data_ratio``: source steps / re-timed steps, summed over episodes (the paper's Data Ratio);
* ``successes``, ``episodes``, ``success_rate`` (in [0, 1]);
* ``motion_error``: mean over episodes of the largest per-segment difference of integrated motion (paper's Motion Err.);
* ``controller_gap_pos`` / ``controller_gap_rot``: mean over executed steps of the distance between the end-effector
  motion requested by the action (translation x 0.05 m, rotation x 0.5 rad, robosuite's OSC_POSE scaling) and the
  motion realized in that step (m, rad), the paper's Table 6;
* ``clipped_fraction``: fraction of re-timed translation / rotation components outside the controller's [-1, 1].

A simulator exception in one episode counts as a failure with its reason (``per_episode[i].reason``).
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import sys
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tempovla.common import format_speed

#: Extra still steps after the last action, at most, for a released object to settle (scaled by 1/s too).
HOLD_STEPS = 30


def start_of(episode: Any) -> tuple[np.ndarray, int]:
    """``(state, settle steps)`` that reproduce the start of a demonstration exactly: a demo recorded after LIBERO's
    settle steps (``tempovla generate`` keeps its ``init_state`` and ``settle_steps``) is replayed from that state
    with the same settle; any other from ``states[0]`` as stored."""
    attrs = episode.attrs
    if "init_state" in attrs and int(attrs.get("settle_steps", 0)) > 0:
        return np.asarray(attrs["init_state"], dtype=np.float64), int(attrs["settle_steps"])
    return np.asarray(episode.states[0], dtype=np.float64), 0


@dataclass(frozen=True)
class ReplayConfig:
    """Arguments of ``tempovla replay``.

    Args:
        dataset: an HDF5 file or a folder of them (written by ``tempovla generate``, in LIBERO's format with
            ``suite`` / ``task_index`` attributes, or LIBERO's released files, whose ``bddl_file_name`` names the
            task).
        speeds: speeds to replay at.
        mode: re-timing mode, ``"exact"`` or ``"paper"``.
        episodes: replay at most this many demonstrations per file (None = all).
        seed: seed of the re-timing offsets.
        workers: processes (files are spread over them).
        controller: execution-side controller preset (``tempovla.sim.controller``; default: LIBERO's own).
    """

    dataset: str
    speeds: tuple[float, ...] = (0.5, 0.75, 1.0, 1.25, 1.5, 2.0)
    mode: str = "exact"
    episodes: int | None = None
    seed: int = 0
    workers: int = 1
    controller: str = "default"

    def __post_init__(self) -> None:
        from tempovla.retime import MODES
        from tempovla.sim.controller import controller_preset

        controller_preset(self.controller)  # an unknown preset fails here, with a did-you-mean

        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; valid modes: {', '.join(MODES)}")
        if not self.speeds or any(not (s > 0 and math.isfinite(s)) for s in self.speeds):
            raise ValueError(f"speeds must be positive numbers, got {self.speeds}")
        if self.episodes is not None and self.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {self.episodes}")
        if self.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {self.workers}")


def dataset_files(path: str | Path) -> list[Path]:
    """The HDF5 files of a dataset (one file, or every ``*.hdf5`` / ``*.h5`` in a folder, sorted), or a LeRobot v3
    dataset directory as one unit (``load_units`` splits it by task)."""
    p = Path(path)
    if p.is_file():
        return [p]
    if p.is_dir() and (p / "meta" / "info.json").is_file():
        return [p]
    if p.is_dir():
        files = sorted([*p.glob("*.hdf5"), *p.glob("*.h5")])
        if files:
            return files
        raise ValueError(f"no .hdf5 files in {p}")
    raise ValueError(f"dataset not found: {p}")


def _file_task(path: Path, attrs: dict[str, Any]) -> tuple[str, int]:
    suite, index = attrs.get("suite"), attrs.get("task_index")
    if suite is None or index is None:
        env_args = attrs.get("env_args")
        if isinstance(env_args, str):
            kw = json.loads(env_args).get("env_kwargs", {})
            suite, index = kw.get("suite", suite), kw.get("task_index", index)
    if (suite is None or index is None) and attrs.get("bddl_file_name"):
        # LIBERO's released files name their task by its BDDL file only
        from tempovla.sim.env import find_task

        return find_task(str(attrs["bddl_file_name"]), str(attrs.get("problem_name", "")))
    if suite is None or index is None:
        raise ValueError(
            f"{path}: no suite / task_index or bddl_file_name attributes; cannot tell which LIBERO task to replay in"
        )
    return str(suite), int(index)


def load_units(path: Path, episodes: int | None = None) -> list[tuple[str, int, list[Any]]]:
    """Read and validate one file or LeRobot dataset: ``(suite, task index, episodes)`` per task, in order of first
    appearance (an HDF5 file holds one task; a LeRobot export keeps each episode's ``suite`` / ``task_index``)."""
    from tempovla.data import read_episodes
    from tempovla.retime import ActionLayout

    eps = read_episodes(path, load_obs=False)
    if not eps:
        raise ValueError(f"{path}: no demonstrations")
    layout = ActionLayout.preset("libero")
    groups: dict[tuple[str, int], list[Any]] = {}
    for ep in eps:
        if ep.actions.ndim != 2 or ep.actions.shape[1] != layout.dim:
            raise ValueError(
                f"{path}: {ep.name} has actions of width {ep.actions.shape[-1]}, the libero layout needs {layout.dim}"
            )
        if ep.states is None or len(ep.states) == 0:
            raise ValueError(f"{path}: {ep.name} has no stored simulator states; replay needs states[0]")
        groups.setdefault(_file_task(path, ep.attrs), []).append(ep)
    return [(suite, task, group[:episodes] if episodes else group) for (suite, task), group in groups.items()]


def iter_units(
    dataset: str | Path, episodes: int | None = None, files: set[int] | None = None
) -> Iterator[tuple[int, Path, str, int, list[Any]]]:
    """``(file index, path, suite, task, episodes)`` for every task of a dataset, in the folder's order. The file
    index is the one :func:`replay` seeds that file's re-timing with, so a trace of file ``i`` re-times exactly as
    the replay did. ``files``: only these indices. An empty task file (a task that kept no demo) is skipped with a
    warning; any other unreadable file is an error."""
    for i, f in enumerate(dataset_files(dataset)):
        if files is not None and i not in files:
            continue
        for suite, task, eps in _units_or_skip(f, episodes):
            yield i, f, suite, task, eps


def _units_or_skip(path: Path, episodes: int | None, *, alone: bool = False) -> list[tuple[str, int, list[Any]]]:
    """:func:`load_units`, or ``[]`` with a warning for an empty task file (a task that kept no demo); ``alone``: the
    dataset is this one file, whose emptiness is then the error."""
    from tempovla.data.episodes import EmptyEpisodeFile

    try:
        return load_units(path, episodes)
    except EmptyEpisodeFile as exc:
        if alone:
            raise
        print(f"warning: skipping {exc}", file=sys.stderr)
        return []


def replay_actions(
    env: Any, init_state: np.ndarray, actions: np.ndarray, budget: int, *, settle_steps: int = 0
) -> dict[str, Any]:
    """Execute ``actions`` open-loop from ``init_state`` (after ``settle_steps`` no-op steps, not counted), then hold
    still until success or ``budget`` steps.

    Returns:
        ``success``, ``steps`` (executed), ``gap_pos`` / ``gap_rot`` (sums over the action steps) and ``n_gap``.
    """
    from tempovla.sim.controller import step_gap

    env.reset(init_state, settle_steps=settle_steps)
    gap_pos = gap_rot = 0.0
    success = False
    steps = 0
    pos, rot = env.eef_pose()
    # A controller preset may admit larger actions (and sub-steps); LIBERO's own controller clips to [-1, 1].
    limit = env.action_limit() if hasattr(env, "action_limit") else 1.0
    for a in actions[:budget]:
        a = np.clip(a, -limit, limit)
        env.step(a)
        steps += 1
        new_pos, new_rot = env.eef_pose()
        g_pos, g_rot = step_gap(a, pos, rot, new_pos, new_rot, action_range=limit)
        gap_pos += g_pos
        gap_rot += g_rot
        pos, rot = new_pos, new_rot
        if env.check_success():
            success = True
            break
    n_gap = steps
    if not success:
        still = np.zeros(7)
        still[6] = actions[-1, 6] if len(actions) else -1.0
        settle = min(budget - steps, HOLD_STEPS)
        for _ in range(max(settle, 0)):
            env.step(still)
            steps += 1
            if env.check_success():
                success = True
                break
    return {"success": success, "steps": steps, "gap_pos": gap_pos, "gap_rot": gap_rot, "n_gap": n_gap}


def _replay_file(cfg: ReplayConfig, file_index: int, path: str) -> list[dict[str, Any]]:
    """Worker: replay every selected demonstration of one file at every speed (LIBERO's chatter goes to stderr)."""
    import contextlib
    import sys

    with contextlib.redirect_stdout(sys.stderr):
        return _replay_file_quiet(cfg, file_index, path)


def _replay_file_quiet(cfg: ReplayConfig, file_index: int, path: str) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    ep_offset = 0
    for suite, task, eps in load_units(Path(path), cfg.episodes):
        rows += _replay_unit(cfg, file_index, path, suite, task, eps, ep_offset)
        ep_offset += len(eps)
    return rows


def _replay_unit(
    cfg: ReplayConfig, file_index: int, path: str, suite: str, task: int, eps: list[Any], ep_offset: int
) -> list[dict[str, Any]]:
    from tempovla.retime import ActionLayout, motion_error, retime, segment
    from tempovla.sim.controller import make_controlled_env
    from tempovla.sim.env import MAX_STEPS

    layout = ActionLayout.preset("libero")
    env = make_controlled_env(suite, task, cfg.controller)
    rows: list[dict[str, Any]] = []
    try:
        for ep_index, ep in enumerate(eps, start=ep_offset):
            bounds = segment(ep.actions, layout)
            for speed_index, speed in enumerate(cfg.speeds):
                rng = np.random.default_rng([cfg.seed, file_index, ep_index, speed_index])
                r = retime(ep.actions, speed, layout, rng=rng, mode=cfg.mode, boundaries=bounds)
                moved = r.actions[:, :6]
                row: dict[str, Any] = {
                    "file": Path(path).name,
                    "episode": ep.name,
                    "speed": float(speed),
                    "source_steps": len(ep.actions),
                    "retimed_steps": len(r.actions),
                    "motion_error": float(motion_error(ep.actions, r, layout)),
                    "clipped": int((np.abs(moved) > 1.0).sum()),
                    "components": int(moved.size),
                }
                budget = math.ceil(MAX_STEPS[suite] / speed)
                # the demo itself may be longer than the suite's budget; never cut a replay short of its own length
                budget = max(budget, len(r.actions) + math.ceil(HOLD_STEPS / speed))
                if hasattr(env, "set_speed"):
                    env.set_speed(speed)
                try:
                    start, settle = start_of(ep)
                    res = replay_actions(env, start, r.actions, budget, settle_steps=settle)
                    row.update(res)
                    row["reason"] = "" if res["success"] else "goal not reached"
                except Exception as exc:  # noqa: BLE001 - one broken episode must not end the run
                    row.update(
                        {
                            "success": False,
                            "steps": 0,
                            "gap_pos": 0.0,
                            "gap_rot": 0.0,
                            "n_gap": 0,
                            "reason": f"simulator error: {type(exc).__name__}: {exc}",
                        }
                    )
                    env.close()
                    env = make_controlled_env(suite, task, cfg.controller)
                rows.append(row)
    finally:
        env.close()
    return rows


def aggregate(rows: Sequence[dict[str, Any]], speeds: Sequence[float]) -> list[dict[str, Any]]:
    """Per-speed summary of per-episode rows (the JSON ``speeds`` list)."""
    out = []
    for s in speeds:
        sel = [r for r in rows if r["speed"] == float(s)]
        n = len(sel)
        succ = sum(bool(r["success"]) for r in sel)
        n_gap = sum(r["n_gap"] for r in sel)
        comps = sum(r["components"] for r in sel)
        out.append(
            {
                "speed": float(s),
                "data_ratio": sum(r["source_steps"] for r in sel) / max(sum(r["retimed_steps"] for r in sel), 1),
                "successes": succ,
                "episodes": n,
                "success_rate": succ / n if n else 0.0,
                "motion_error": float(np.mean([r["motion_error"] for r in sel])) if sel else 0.0,
                "controller_gap_pos": sum(r["gap_pos"] for r in sel) / max(n_gap, 1),
                "controller_gap_rot": sum(r["gap_rot"] for r in sel) / max(n_gap, 1),
                "clipped_fraction": sum(r["clipped"] for r in sel) / max(comps, 1),
            }
        )
    return out


def _replayable(files: list[Path], episodes: int | None) -> list[tuple[int, Path]]:
    """Validate every file before any simulation (fail fast on a bad one); a folder's empty task files (a task that
    kept no demo) are skipped with a warning, a dataset with nothing left is an error. Each file keeps its index in
    the folder, which seeds its re-timing: skipping one does not change the others' results."""
    keep = [(i, f) for i, f in enumerate(files) if _units_or_skip(f, episodes, alone=len(files) == 1)]
    if not keep:
        raise ValueError(f"no file of {files[0].parent} holds a demonstration")
    return keep


def replay(cfg: ReplayConfig, *, show_progress: bool = True) -> dict[str, Any]:
    """Replay a dataset at every speed; returns ``{"speeds": [...], "per_episode": [...], "mode", ...}``."""
    files = _replayable(dataset_files(cfg.dataset), cfg.episodes)
    from tqdm import tqdm

    rows: list[dict[str, Any]] = []
    with tqdm(
        total=len(files), desc=f"replay {cfg.mode}", unit="file", disable=not show_progress, dynamic_ncols=True
    ) as bar:
        if cfg.workers == 1 or len(files) == 1:
            for i, f in files:
                rows += _replay_file(cfg, i, str(f))
                bar.update(1)
        else:
            ctx = mp.get_context("spawn")
            with ProcessPoolExecutor(max_workers=min(cfg.workers, len(files)), mp_context=ctx) as pool:
                futures = [pool.submit(_replay_file, cfg, i, str(f)) for i, f in files]
                results: list[list[dict[str, Any]]] = []
                for fut in futures:
                    results.append(fut.result())
                    bar.update(1)
                for r in results:
                    rows += r
    from tempovla.sim.controller import controller_preset

    return {
        "mode": cfg.mode,
        "controller": controller_preset(cfg.controller).to_dict(),
        "dataset": str(cfg.dataset),
        "seed": cfg.seed,
        "speeds": aggregate(rows, cfg.speeds),
        "per_episode": rows,
    }


def format_table(result: dict[str, Any]) -> str:
    """A markdown table like the paper's Table 1 (plus the controller gap and clipping)."""
    lines = [
        f"Replay of re-timed demonstrations ({result['mode']} mode)",
        "",
        "| Target s | Data Ratio | Succ. (#) | SR (%) | Motion Err. | Gap pos (m) | Gap rot (rad) | Clipped (%) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in result["speeds"]:
        lines.append(
            f"| {format_speed(s['speed'])} | {s['data_ratio']:.2f} | {s['successes']}/{s['episodes']} | "
            f"{100 * s['success_rate']:.1f} | {s['motion_error']:.1e} | {s['controller_gap_pos']:.4f} | "
            f"{s['controller_gap_rot']:.4f} | {100 * s['clipped_fraction']:.2f} |"
        )
    fails = [r for r in result["per_episode"] if r["reason"].startswith("simulator error")]
    if fails:
        lines += ["", f"{len(fails)} episode(s) failed with a simulator error, e.g. {fails[0]['reason']}"]
    return "\n".join(lines)
