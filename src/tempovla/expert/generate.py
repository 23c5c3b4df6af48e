"""Generate LIBERO demonstration datasets with the human-paced scripted experts (``tempovla generate``).

Output: one robomimic / LIBERO-format HDF5 file per task, ``<out>/<suite>_task<k>_<task name>_demo.hdf5``::

    data/                       attrs: env_args (JSON), tempovla_format=1, suite, task_index, task_name,
                                       language_instruction, layout="libero", seed, num_demos, total, state_keys (JSON)
    data/demo_i/actions         (T, 7) float64
    data/demo_i/obs/<key>       (T, ...) state (float32 flat vector), robot0_eef_pos, ..., <object>_pos / _quat, and
                                agentview_rgb / eye_in_hand_rgb (uint8) with --images
    data/demo_i/states          (T, S) float64 MuJoCo states before each action (states[0]: after the settle steps)
    data/demo_i/rewards, dones  (T,)
    data/demo_i                 attrs: init_state (S,) the state the episode started from, before the settle steps;
                                       init_source ("sampled" or "fixed"), init_state_index (-1 when sampled),
                                       placement_seed, settle_steps, attempt

Held out by construction: LIBERO's 50 fixed initial states per task are evaluation states, so by default episode ``a``
of task ``k`` (its *attempt* index) starts from a fresh placement that LIBERO's own samplers draw with numpy seeded by
:func:`placement_seed` ``(seed, k, a)``; ``init_states="fixed"`` (``--init-states fixed``) starts it from fixed state
``a mod 50`` instead. Either way the episode first runs LIBERO's 10 no-op settle steps (as the evaluation does before
the policy acts; not recorded), then draws its pace from ``default_rng([seed, k, a])``: every episode is a pure
function of ``(seed, task, attempt)`` and the dataset does not depend on ``--workers`` or on interruptions.

Atomic and resumable: each finished attempt is written to ``<out>/.partial/task<k>/attempt_<a>.npz`` (temporary name,
then rename); when a task has its episodes, the task file is assembled from those shards into a temporary name and
renamed, then the shards are removed. A re-run skips complete task files and finished attempts.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import queue as queue_mod
import re
import shutil
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tempovla.common import atomic_path, write_json_atomic
from tempovla.data.obs_names import SCENE_VIEW
from tempovla.expert.primitives import SUCCESS_HOLD, THROWN_REASON

FORMAT_VERSION = 1
#: Where an episode's initial state comes from: fresh placements (default) or LIBERO's fixed evaluation states.
INIT_STATE_SOURCES = ("sampled", "fixed")
#: Step cap of one expert episode per suite (retries included). LIBERO's own libero_10 demos are about twice as long
#: as the other suites' (openpi's budgets, set just above each suite's longest training demo: 220 / 280 / 300 steps,
#: 520 for libero_10, whose longest demo has 505 steps), and a libero_10 task is two of the other suites' tasks in a
#: row (two objects, each possibly with a retry): it gets twice the cap.
EXPERT_MAX_STEPS = {"libero_spatial": 600, "libero_object": 600, "libero_goal": 600, "libero_10": 1200}


@dataclass(frozen=True)
class GenerateConfig:
    """Arguments of ``tempovla generate``.

    Args:
        suite: LIBERO suite name.
        episodes_per_task: successful episodes to keep per task.
        out: output folder.
        tasks: task indices (None = all tasks of the suite).
        images: also render and store the two 128x128 cameras.
        workers: worker processes (tasks are spread over them).
        seed: base seed.
        max_attempts: attempts per task before giving up (None = ``3 * episodes_per_task + 10``).
        max_steps: step cap of one expert episode (None = the suite's :data:`EXPERT_MAX_STEPS`).
        init_states: ``"sampled"`` (fresh placements from LIBERO's samplers, the default: the fixed states stay
            unseen for evaluation) or ``"fixed"`` (the task's fixed initial states, attempt ``a`` from ``a mod 50``).
        settle_steps: LIBERO's no-op settle steps before recording starts.
        success_hold: a demo ends once the goal has held this many steps past its first success
            (:data:`tempovla.expert.primitives.SUCCESS_HOLD`, LIBERO's collection rule; 0 stops at the first success).
    """

    suite: str
    episodes_per_task: int
    out: str
    tasks: tuple[int, ...] | None = None
    images: bool = False
    workers: int = 1
    seed: int = 0
    max_attempts: int | None = None
    max_steps: int | None = None
    init_states: str = "sampled"
    settle_steps: int = 10
    success_hold: int = SUCCESS_HOLD

    def __post_init__(self) -> None:
        from tempovla.sim.env import check_suite

        check_suite(self.suite)
        if self.init_states not in INIT_STATE_SOURCES:
            raise ValueError(f"--init-states must be one of {', '.join(INIT_STATE_SOURCES)}, got {self.init_states!r}")
        if self.settle_steps < 0:
            raise ValueError(f"settle_steps must be >= 0, got {self.settle_steps}")
        if self.success_hold < 0:
            raise ValueError(f"success_hold must be >= 0, got {self.success_hold}")
        if self.episodes_per_task < 1:
            raise ValueError(f"--episodes-per-task must be >= 1, got {self.episodes_per_task}")
        if self.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {self.workers}")
        if self.max_attempts is not None and self.max_attempts < self.episodes_per_task:
            raise ValueError(f"max_attempts ({self.max_attempts}) must be >= episodes_per_task")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")

    @property
    def step_cap(self) -> int:
        """The step cap one expert episode runs under: ``max_steps``, or the suite's :data:`EXPERT_MAX_STEPS`."""
        return self.max_steps if self.max_steps is not None else EXPERT_MAX_STEPS[self.suite]

    def resolved(self) -> dict[str, Any]:
        """The settings as :func:`dataclasses.asdict`, with the step cap resolved (what a task file records)."""
        return {**asdict(self), "max_steps": self.step_cap}

    @property
    def attempts(self) -> int:
        return self.max_attempts if self.max_attempts is not None else 3 * self.episodes_per_task + 10


def task_filename(suite: str, index: int, name: str) -> str:
    """File name of a task's dataset."""
    safe = re.sub(r"[^A-Za-z0-9_]+", "_", name)[:120]
    return f"{suite}_task{index}_{safe}_demo.hdf5"


def episode_rng(seed: int, task: int, attempt: int) -> np.random.Generator:
    """The generator of one episode: a pure function of (seed, task, attempt)."""
    return np.random.default_rng([seed, task, attempt])


def placement_seed(seed: int, task: int, attempt: int) -> int:
    """The 32-bit seed of one episode's fresh placement (independent of its pace generator)."""
    return int(np.random.SeedSequence([seed, task, attempt, 7919]).generate_state(1)[0])


# ------------------------------------------------------------------------------------------------------------ shards
def _atomic_savez(path: Path, arrays: dict[str, np.ndarray]) -> None:
    # uncompressed: a shard lives until its task's file is assembled, and the HDF5 file compresses the frames once
    # (compressing them here as well cost a camera demo about a fifth of its core-seconds)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)


def is_camera(array: np.ndarray) -> bool:
    """Whether a recorded array is a camera's frames, ``(T, H, W, 3)`` uint8."""
    return array.dtype == np.uint8 and array.ndim == 4 and array.shape[-1] == 3


def _shard_arrays(
    result: Any, attempt: int, init_index: int, init_state: np.ndarray, seed: int, success_hold: int
) -> dict[str, np.ndarray]:
    arrays: dict[str, np.ndarray] = {
        "success": np.array(result.success),
        "success_hold": np.array(success_hold),
        "reason": np.array(result.reason),
        "attempt": np.array(attempt),
        "init_index": np.array(init_index),
        "init_state": np.asarray(init_state, dtype=np.float64),
        "placement_seed": np.array(seed, dtype=np.int64),
    }
    if result.success:
        arrays["actions"] = result.actions
        arrays["states"] = result.states
        arrays["rewards"] = result.rewards
        for key in result.obs[0]:
            if key == SCENE_VIEW:  # the scene view for videos and a VLM: agentview_rgb again, not data
                continue
            arrays[f"obs__{key}"] = np.stack([o[key] for o in result.obs])
    return arrays


def _run_task(cfg: GenerateConfig, task: int, progress: Any) -> dict[str, Any]:
    """Worker: generate the missing attempts of one task, then assemble its file. Returns the task's summary."""
    from tempovla.expert.planner import plan_for_env
    from tempovla.expert.run import run_expert
    from tempovla.sim.env import init_states, make_env, state_keys_json, task_info

    info = task_info(cfg.suite, task)
    out = Path(cfg.out)
    final = out / task_filename(cfg.suite, task, info.name)
    summary_path = out / ".summary" / f"task{task}.json"
    if final.exists() and summary_path.exists():
        summary = json.loads(summary_path.read_text())
        if progress is not None:
            progress.put(("done", task, summary["kept"]))
        return summary
    shard_dir = out / ".partial" / f"task{task}"
    shard_dir.mkdir(parents=True, exist_ok=True)
    starts = init_states(cfg.suite, task)
    env = None
    kept: list[int] = []
    attempts = 0
    reasons: dict[str, int] = {}
    t0 = time.time()
    try:
        for attempt in range(cfg.attempts):
            shard = shard_dir / f"attempt_{attempt:05d}.npz"
            if shard.exists():
                with np.load(shard) as z:
                    ok, reason = bool(z["success"]), str(z["reason"])
                    _check_shard(cfg, shard, z)
            else:
                if env is None:
                    env = make_env(cfg.suite, task, images=cfg.images)
                    # refused before the first attempt, not after all of them: a goal no skill covers raises
                    # UnsupportedGoal (a ValueError naming the predicate), outside the per-attempt fault handler
                    plan_for_env(env)
                if cfg.init_states == "fixed":
                    init_index, pseed = attempt % len(starts), -1
                else:
                    init_index, pseed = -1, placement_seed(cfg.seed, task, attempt)
                try:
                    start = starts[init_index] if init_index >= 0 else env.sample_init_state(pseed)
                    result = run_expert(
                        env,
                        start,
                        episode_rng(cfg.seed, task, attempt),
                        max_steps=cfg.step_cap,
                        settle_steps=cfg.settle_steps,
                        success_hold=cfg.success_hold,
                    )
                except Exception as exc:  # noqa: BLE001 - a simulator fault costs one attempt, not the run
                    env.close()
                    env = None
                    ok, reason = False, f"{type(exc).__name__}: {exc}"
                    _atomic_savez(
                        shard,
                        {
                            "success": np.array(False),
                            "reason": np.array(reason),
                            "attempt": np.array(attempt),
                            "init_index": np.array(init_index),
                        },
                    )
                else:
                    ok, reason = result.success, result.reason or "goal not reached"
                    _atomic_savez(shard, _shard_arrays(result, attempt, init_index, start, pseed, cfg.success_hold))
            attempts += 1
            if ok:
                kept.append(attempt)
                if progress is not None:
                    progress.put(("episode", task, 1))
            else:
                reasons[reason] = reasons.get(reason, 0) + 1
            if len(kept) >= cfg.episodes_per_task:
                break
        if env is None:
            env = make_env(cfg.suite, task, images=False)
        _assemble(cfg, task, info, env.env_args(), state_keys_json(env), shard_dir, kept, final)
    finally:
        if env is not None:
            env.close()
    summary = {
        "task": task,
        "name": info.name,
        "kept": len(kept),
        "attempts": attempts,
        "success_rate": len(kept) / max(attempts, 1),
        # placements that threw an object before the first action and then failed: the scene, not the expert
        "thrown": reasons.get(THROWN_REASON, 0),
        "failures": reasons,
        "file": final.name,
        "seconds": round(time.time() - t0, 1),
    }
    write_json_atomic(summary_path, summary, sort_keys=True)
    shutil.rmtree(shard_dir, ignore_errors=True)
    if progress is not None:
        progress.put(("done", task, len(kept)))
    return summary


def _assemble(
    cfg: GenerateConfig,
    task: int,
    info: Any,
    env_args: dict[str, Any],
    state_keys: str,
    shard_dir: Path,
    kept: Sequence[int],
    final: Path,
) -> None:
    """Write the task file from its successful shards, in attempt order, atomically and deterministically."""
    import h5py

    total = 0
    # track_times=False everywhere: HDF5 would otherwise stamp creation times and break bit-identical outputs
    with atomic_path(final) as tmp, h5py.File(tmp, "w", track_order=True) as f:
        data = f.create_group("data", track_order=True)
        for i, attempt in enumerate(kept):
            with np.load(shard_dir / f"attempt_{attempt:05d}.npz") as z:
                g = data.create_group(f"demo_{i}", track_order=True)
                actions = z["actions"]
                n = len(actions)
                total += n
                g.create_dataset("actions", data=actions, track_times=False)
                g.create_dataset("states", data=z["states"], track_times=False)
                g.create_dataset("rewards", data=z["rewards"], track_times=False)
                dones = np.zeros(n, np.int64)
                dones[-1] = 1
                g.create_dataset("dones", data=dones, track_times=False)
                obs = g.create_group("obs", track_order=True)
                for key in sorted(k for k in z.files if k.startswith("obs__")):
                    arr = z[key]
                    if is_camera(arr):  # compressed, one chunk a frame: a training sample reads one frame
                        obs.create_dataset(
                            key[5:], data=arr, chunks=(1, *arr.shape[1:]), compression="gzip", track_times=False
                        )
                    else:
                        obs.create_dataset(key[5:], data=arr, track_times=False)
                g.attrs["num_samples"] = n
                g.attrs["attempt"] = int(attempt)
                g.attrs["init_state_index"] = int(z["init_index"])
                g.attrs["init_source"] = "fixed" if int(z["init_index"]) >= 0 else "sampled"
                g.attrs["init_state"] = z["init_state"]
                g.attrs["placement_seed"] = int(z["placement_seed"])
                g.attrs["settle_steps"] = cfg.settle_steps
        data.attrs["env_args"] = json.dumps(env_args, sort_keys=True)
        data.attrs["tempovla_format"] = FORMAT_VERSION
        data.attrs["suite"] = cfg.suite
        data.attrs["task_index"] = task
        data.attrs["task_name"] = info.name
        data.attrs["language_instruction"] = info.language
        data.attrs["layout"] = "libero"
        data.attrs["seed"] = cfg.seed
        data.attrs["num_demos"] = len(kept)
        data.attrs["total"] = total
        data.attrs["state_keys"] = state_keys
        data.attrs["init_states"] = cfg.init_states
        data.attrs["settle_steps"] = cfg.settle_steps
        data.attrs["generator"] = json.dumps(
            {k: v for k, v in cfg.resolved().items() if k not in ("out", "workers")}, sort_keys=True
        )


#: Generator settings that decide a task file's content; resuming under other values would mix two datasets.
RESUME_KEYS = (
    "suite",
    "episodes_per_task",
    "seed",
    "images",
    "max_attempts",
    "max_steps",
    "init_states",
    "settle_steps",
    "success_hold",
)
#: What a file written before a key existed was generated with (files of format 1 before the held-out protocol;
#: before ``success_hold``, demos stopped at their first successful step).
RESUME_DEFAULTS = {"init_states": "fixed", "settle_steps": 0, "success_hold": 0}


def _check_resumable(cfg: GenerateConfig, task: int, name: str) -> None:
    """A finished task file is reused only if it was generated with the same settings; otherwise a one-line error."""
    final = Path(cfg.out) / task_filename(cfg.suite, task, name)
    if not final.exists():
        return
    import h5py

    with h5py.File(final, "r") as f:
        saved = {**RESUME_DEFAULTS, **json.loads(f["data"].attrs.get("generator", "{}"))}
    asked = cfg.resolved()
    diff = [f"{k}={saved[k]!r} (asked {asked[k]!r})" for k in RESUME_KEYS if k in saved and saved[k] != asked[k]]
    if diff:
        raise ValueError(
            f"{final} was generated with {', '.join(diff)}: choose another --out, or delete that file to regenerate it"
        )


def _check_shard(cfg: GenerateConfig, shard: Path, z: Any) -> None:
    """A finished attempt is reused only if it was made the way this run makes them (one line otherwise)."""
    if "init_index" in z.files and "init_state" not in z.files and bool(z["success"]):
        raise ValueError(
            f"{shard} was written by an older tempovla (before fresh placements and settle steps); "
            f"delete {shard.parent} to regenerate that task"
        )
    fixed = int(z["init_index"]) >= 0 if "init_index" in z.files else None
    if fixed is not None and "init_state" in z.files and fixed != (cfg.init_states == "fixed"):
        made = "fixed" if fixed else "sampled"
        raise ValueError(
            f"{shard} was made with init_states={made!r} (asked {cfg.init_states!r}): choose another --out, or "
            f"delete {shard.parent} to regenerate that task"
        )
    hold = int(z["success_hold"]) if "success_hold" in z.files else 0
    if bool(z["success"]) and hold != cfg.success_hold:
        raise ValueError(
            f"{shard} was recorded to {hold} steps past its first success (asked {cfg.success_hold}): choose "
            f"another --out, or delete {shard.parent} to regenerate that task"
        )


# -------------------------------------------------------------------------------------------------------------- main
class _Direct:
    """In-process stand-in for the workers' progress queue: events update the bar at once."""

    def __init__(self, handler: Any) -> None:
        self.handler = handler

    def put(self, event: tuple[str, int, int]) -> None:
        self.handler(event)


def generate(cfg: GenerateConfig, *, show_progress: bool = True) -> list[dict[str, Any]]:
    """Generate (or finish) a dataset; returns one summary dict per task and prints a per-task success summary.

    Args:
        cfg: what to generate.
        show_progress: draw a tqdm progress bar on stderr.
    """
    from tempovla.sim.env import n_tasks, task_info

    total_tasks = n_tasks(cfg.suite)
    tasks = list(cfg.tasks) if cfg.tasks is not None else list(range(total_tasks))
    from tempovla.expert.planner import check_heads
    from tempovla.sim.goal_state import bddl_goal

    for t in tasks:
        info = task_info(cfg.suite, t)  # raises for an out-of-range index
        _check_resumable(cfg, t, info.name)
        try:
            check_heads(bddl_goal(info.bddl_file))
        except ValueError as exc:
            raise type(exc)(f"{cfg.suite} task {t} ({info.name}): {exc}") from None
    Path(cfg.out).mkdir(parents=True, exist_ok=True)
    summaries: dict[int, dict[str, Any]] = {}
    from tqdm import tqdm

    bar = tqdm(
        total=len(tasks) * cfg.episodes_per_task,
        desc=f"generate {cfg.suite}",
        unit="ep",
        disable=not show_progress,
        dynamic_ncols=True,
    )
    per_task = dict.fromkeys(tasks, 0)

    def on_event(event: tuple[str, int, int]) -> None:
        kind, task, n = event
        if kind == "episode":
            per_task[task] += n
            bar.update(n)
        elif kind == "done":  # a resumed task reports its count at once
            bar.update(max(0, n - per_task[task]))
            per_task[task] = max(per_task[task], n)

    try:
        if cfg.workers == 1 or len(tasks) == 1:
            direct = _Direct(on_event)
            for t in tasks:
                summaries[t] = _run_task(cfg, t, direct)
        else:
            ctx = mp.get_context("spawn")
            with ctx.Manager() as manager:
                q = manager.Queue()
                with ProcessPoolExecutor(max_workers=min(cfg.workers, len(tasks)), mp_context=ctx) as pool:
                    futures = {pool.submit(_run_task, cfg, t, q): t for t in tasks}
                    pending = set(futures)
                    while pending:
                        try:
                            on_event(q.get(timeout=0.2))
                        except queue_mod.Empty:
                            pass
                        for fut in [f for f in pending if f.done()]:
                            pending.discard(fut)
                            summaries[futures[fut]] = fut.result()
                    while not q.empty():
                        on_event(q.get())
    finally:
        bar.close()
    ordered = [summaries[t] for t in tasks]
    for s in ordered:
        thrown = s.get("thrown", 0)  # summaries written before it was counted have none
        calm = f", {s['kept']}/{s['attempts'] - thrown} where the placement threw nothing" if thrown else ""
        print(
            f"task {s['task']:2d}  {s['kept']:3d}/{cfg.episodes_per_task} kept  expert success "
            f"{100 * s['success_rate']:5.1f}% ({s['kept']}/{s['attempts']} attempts{calm})  {s['name']}"
        )
    kept = sum(s["kept"] for s in ordered)
    att = sum(s["attempts"] for s in ordered)
    print(
        f"{cfg.suite}: {kept} episodes in {len(ordered)} files, expert success {100 * kept / max(att, 1):.1f}% "
        f"over {att} attempts -> {cfg.out}"
    )
    return ordered


def parse_suites(text: str) -> tuple[str, ...]:
    """``all`` or a comma list of suite names, each checked (one-line error naming a bad one)."""
    from tempovla.sim.env import SUITES, check_suite

    if text.strip() == "all":
        return SUITES
    names = tuple(x.strip() for x in text.split(",") if x.strip())
    if not names:
        raise ValueError(f"--suite needs a suite name, a comma list of them, or all; got {text!r}")
    for name in names:
        check_suite(name)
    if len(set(names)) != len(names):
        raise ValueError(f"--suite names a suite twice: {text!r}")
    return names


def suite_summary(suite: str, summaries: Sequence[dict[str, Any]], episodes_per_task: int) -> dict[str, Any]:
    """One suite's totals: kept demos, attempts, expert success and the core-seconds spent per kept demo (each
    task runs in one process on one core, so a task's seconds are core-seconds; a resumed task counts the seconds
    of the run that made it)."""
    kept = sum(s["kept"] for s in summaries)
    attempts = sum(s["attempts"] for s in summaries)
    seconds = sum(float(s["seconds"]) for s in summaries)
    return {
        "suite": suite,
        "tasks": len(summaries),
        "kept": kept,
        "asked": episodes_per_task * len(summaries),
        "attempts": attempts,
        "success_rate": kept / max(attempts, 1),
        "thrown": sum(s.get("thrown", 0) for s in summaries),
        "core_seconds": round(seconds, 1),
        "core_seconds_per_kept": round(seconds / kept, 1) if kept else None,
        "tasks_short": [s["task"] for s in summaries if s["kept"] < episodes_per_task],
    }


def generate_suites(
    suites: Sequence[str], cfg: GenerateConfig, *, show_progress: bool = True
) -> dict[str, list[dict[str, Any]]]:
    """Generate several suites one after the other into ``<cfg.out>/<suite>`` (resumable like :func:`generate`),
    then print one summary line per suite. ``cfg.suite`` is ignored; every other setting applies to each suite.

    Every suite's goals are checked before any suite starts, so a goal no skill covers stops the run at once.
    """
    from dataclasses import replace

    if cfg.tasks is not None and len(suites) > 1:
        raise ValueError("--tasks applies to one suite; with several suites every task of each is generated")
    from tempovla.expert.planner import check_heads
    from tempovla.sim.env import n_tasks, task_info
    from tempovla.sim.goal_state import bddl_goal

    configs = [replace(cfg, suite=s, out=str(Path(cfg.out) / s)) for s in suites]
    for c in configs:
        for t in c.tasks if c.tasks is not None else range(n_tasks(c.suite)):
            info = task_info(c.suite, t)
            try:
                check_heads(bddl_goal(info.bddl_file))
            except ValueError as exc:
                raise type(exc)(f"{c.suite} task {t} ({info.name}): {exc}") from None
    results = {c.suite: generate(c, show_progress=show_progress) for c in configs}
    rows = [suite_summary(s, results[s], cfg.episodes_per_task) for s in suites]
    write_json_atomic(Path(cfg.out) / "summary.json", {"suites": rows}, sort_keys=True)
    print(f"{'suite':16s} {'kept':>9s} {'attempts':>8s} {'success':>8s} {'core-s':>8s} {'core-s/demo':>11s}")
    for r in rows:
        per = f"{r['core_seconds_per_kept']:.1f}" if r["core_seconds_per_kept"] is not None else "-"
        print(
            f"{r['suite']:16s} {r['kept']:4d}/{r['asked']:<4d} {r['attempts']:8d} {100 * r['success_rate']:7.1f}% "
            f"{r['core_seconds']:8.0f} {per:>11s}"
        )
    return results
