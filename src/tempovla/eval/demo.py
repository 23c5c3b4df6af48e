"""``tempovla demo``: the whole method end to end on this machine, in one command.

1. generate a small libero_object dataset with the human-paced scripted experts (``tempovla generate``);
2. train a speed-conditioned policy on {0.5, 0.75, 1, 1.25, 1.5} and a single-speed baseline, side by side in two
   processes (``tempovla train``);
3. evaluate both across the speeds and with the ``phase`` scheduler ("dynamic") (``tempovla eval``'s engine), on
   LIBERO's fixed initial states, which the generated demos (fresh placements) never started from;
4. write the results JSON, the markdown table, the plots and a README-ready ``SUMMARY.md`` into ``--out``.

Every stage is resumable: a finished dataset or run is reused when the command is run again with the same settings.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from tempovla.common import format_speed, unknown_choice

#: The demo's step-budget rules (:attr:`DemoConfig.budget`).
BUDGETS = ("data", "libero")
#: What the vision demo's policies read: LIBERO's two cameras and the robot's own hand pose and gripper.
VISION_CAMERAS = ("agentview_rgb", "eye_in_hand_rgb")
VISION_STATE_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
#: Training steps of each vision demo policy.
VISION_TRAIN_STEPS = 1500
#: The vision demo's speeds (the state demo adds 2x).
VISION_SPEEDS = (0.5, 0.75, 1.0, 1.25, 1.5)
#: What a demo policy's actions are (:attr:`DemoConfig.targets`).
TARGETS = ("delta", "absolute")
#: The speeds of a demo on absolute targets: trained on 0.5-3x, evaluated at these.
ABSOLUTE_SPEEDS = (0.5, 1.0, 1.5, 2.0, 3.0)
ABSOLUTE_TRAIN_SPEEDS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
#: The controller that executes absolute targets: position-target OSC per speed family with velocity feed-forward.
ABSOLUTE_CONTROLLER = "track_ff"


@dataclass(frozen=True)
class DemoConfig:
    """Budgets of the demo; ``quick`` shrinks every stage (<= 5 minutes on 2 cores)."""

    out: str = "runs/demo"
    suite: str = "libero_object"
    tasks: tuple[int, ...] = (0, 1, 2, 3, 4)
    demos_per_task: int = 20
    preset: str = "tiny"
    conditioning: str = "text"
    train_steps: int = 4000
    batch_size: int = 64
    speeds: tuple[float, ...] = (0.5, 0.75, 1.0, 1.25, 1.5, 2.0)
    #: the dynamic rows: the phase scheduler (reads object poses) and ``safe`` (the robot's own state only)
    schedulers: tuple[str, ...] = ("phase", "safe")
    eval_episodes_per_task: int = 4
    workers: int = 2
    seed: int = 0
    #: ``"data"``: LIBERO's budget rule applied to the generated demos, which are paced slower than LIBERO's human
    #: ones (:func:`~tempovla.eval.config.pace_matched_budget`); ``"libero"``: LIBERO's own budget. Either way the
    #: results also give the success within LIBERO's own budget, from the same episodes.
    budget: str = "data"
    #: a policy on the two cameras and proprioception (:data:`VISION_STATE_KEYS`), the ``vision`` preset, instead of
    #: the state policy that reads the simulator's object poses
    vision: bool = False
    #: ``"delta"``: the demonstrations' delta commands under LIBERO's controller; ``"absolute"``: the poses the hand
    #: should reach (``tempovla targets``) executed by :data:`ABSOLUTE_CONTROLLER` (:meth:`with_absolute`)
    targets: str = "delta"
    #: speeds the policy trains on (default: ``speeds``)
    train_speeds: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.budget not in BUDGETS:
            raise unknown_choice(self.budget, BUDGETS, "demo budget")
        if self.targets not in TARGETS:
            raise unknown_choice(self.targets, TARGETS, "demo targets")

    @property
    def controller(self) -> str:
        return ABSOLUTE_CONTROLLER if self.targets == "absolute" else "default"

    def with_absolute(self) -> DemoConfig:
        """Both policies on absolute targets, trained on 0.5-3x, evaluated up to 3x under the tracking controller."""
        return replace(self, targets="absolute", speeds=ABSOLUTE_SPEEDS, train_speeds=ABSOLUTE_TRAIN_SPEEDS)

    def with_vision(self) -> DemoConfig:
        """The vision demo's budgets (<= 30 minutes on 2 cores): the cameras cost every stage more, so it keeps to
        0.5-1.5x and the phase scheduler."""
        return replace(
            self,
            vision=True,
            preset="vision",
            train_steps=VISION_TRAIN_STEPS,
            speeds=VISION_SPEEDS,
            schedulers=("phase",),
        )

    def quick(self) -> DemoConfig:
        return replace(
            self, tasks=(0, 1), demos_per_task=6, train_steps=1000, eval_episodes_per_task=2, speeds=(0.5, 1.0, 1.5)
        )


def run_cli(args: list[str], log: Path) -> subprocess.Popen:
    """Start ``tempovla ARGS`` in a child process, one BLAS thread, offline, output into ``log``."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    log.parent.mkdir(parents=True, exist_ok=True)
    return subprocess.Popen(
        [sys.executable, "-m", "tempovla.cli", *args], stdout=log.open("w"), stderr=subprocess.STDOUT, env=env
    )


def wait_all(procs: dict[str, tuple[subprocess.Popen, Path]], poll_s: float = 0.5) -> dict[str, float]:
    """Wait for every ``{name: (process, log)}``; the first failure raises with the tail of its log.

    Returns when each process ended (``time.perf_counter()``, to within ``poll_s``): processes run side by side,
    so waiting on them in turn would date a quick one by the slow one before it.
    """
    ended: dict[str, float] = {}
    while True:
        for name, (proc, log) in procs.items():
            if name in ended or proc.poll() is None:
                continue
            if proc.returncode != 0:
                tail = log.read_text().strip().splitlines()[-5:]
                raise RuntimeError(f"stage {name!r} failed (log {log}):\n" + "\n".join(tail))
            ended[name] = time.perf_counter()
        if len(ended) == len(procs):
            return ended
        time.sleep(poll_s)


def run_demo(cfg: DemoConfig) -> dict:
    from tempovla.common import write_json_atomic
    from tempovla.eval.episodes_log import log_header, read_log
    from tempovla.eval.evaluate import EvalConfig, evaluate, without_per_step
    from tempovla.eval.report import (
        markdown_table,
        plot_dynamic_speeds,
        plot_motion_trails,
        plot_speed_curves,
    )

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    data = out / "data"
    tasks = ",".join(map(str, cfg.tasks))
    print(f"[1/3] generating {cfg.demos_per_task} demos x {len(cfg.tasks)} tasks of {cfg.suite} into {data}")
    gen = ["generate", "--suite", cfg.suite, "--episodes-per-task", str(cfg.demos_per_task), "--tasks", tasks]
    gen += ["--out", str(data), "--workers", str(cfg.workers), "--seed", str(cfg.seed)]
    gen += ["--images"] if cfg.vision else []
    log = out / "logs" / "generate.log"
    wait_all({"generate": (run_cli(gen, log), log)})
    if cfg.targets == "absolute":
        absolute = out / "data_absolute"
        print(f"      absolute targets of the demos into {absolute}")
        log = out / "logs" / "targets.log"
        wait_all({"targets": (run_cli(["targets", str(data), "--out", str(absolute), "--no-progress"], log), log)})
        train_data = absolute
    else:
        train_data = data
    timings["generate_s"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    runs = {"tempo": out / "tempo", "baseline": out / "baseline"}
    speed_sets = {"tempo": ",".join(f"{s:g}" for s in cfg.train_speeds or cfg.speeds), "baseline": "1"}
    print(
        f"[2/3] training 'tempo' on speeds {speed_sets['tempo']} and the single-speed 'baseline' "
        f"({cfg.train_steps} steps each, in parallel)"
    )
    procs = {}
    for name, run in runs.items():
        if (run / "config.json").is_file() and any((run / "checkpoints").glob(f"step_{cfg.train_steps:06d}")):
            print(f"      {name}: reusing {run}")
            continue
        cmd = ["train", "--preset", cfg.preset, "--data", str(train_data), "--speeds", speed_sets[name]]
        cmd += ["--layout", "eef_absolute_quat"] if cfg.targets == "absolute" else []
        cmd += ["--conditioning", cfg.conditioning, "--threads", "1", "--no-progress", "--steps", str(cfg.train_steps)]
        cmd += ["--batch-size", str(cfg.batch_size), "--seed", str(cfg.seed), "--out", str(run)]
        if cfg.vision:
            cmd += ["--image-keys", ",".join(VISION_CAMERAS), "--state-keys", ",".join(VISION_STATE_KEYS)]
        log = out / "logs" / f"train_{name}.log"
        procs[name] = (run_cli(cmd, log), log)
    wait_all(procs)
    timings["train_s"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    max_steps = demo_budget(cfg, data)
    at = ", ".join(f"{format_speed(s)}x" for s in cfg.speeds)
    print(f"[3/3] evaluating 'tempo' at {at} and with {', '.join(cfg.schedulers)}, the single-speed 'baseline' at 1x")
    ecfg = EvalConfig(
        suite=cfg.suite,
        speeds=cfg.speeds,
        schedulers=cfg.schedulers,
        episodes_per_task=cfg.eval_episodes_per_task,
        tasks=cfg.tasks,
        workers=cfg.workers,
        seed=cfg.seed,
        max_steps=max_steps,
        controller=cfg.controller,
    )
    policies = {k: str(v) for k, v in runs.items()}
    log = out / "eval.episodes.jsonl"
    try:
        read_log(log, log_header(policies, ecfg))
    except ValueError as exc:  # retrained runs or other settings: those episodes are of another evaluation
        print(f"      starting the evaluation over ({exc})")
        log.unlink()
    results = evaluate(policies, ecfg, episodes_log=log, resume=True)
    timings["eval_s"] = time.perf_counter() - t2
    timings["total_s"] = time.perf_counter() - t0
    results["demo"] = {"config": asdict(cfg), "timings": timings}
    slim = without_per_step(results)
    write_json_atomic(out / "eval.json", slim)
    table = markdown_table(results)
    (out / "eval.md").write_text(table + "\n")
    plots = []
    try:
        plots.append(plot_speed_curves(results, out / "eval_speed.png"))
        plots.append(plot_dynamic_speeds(results["per_episode"], out / "eval_dynamic.png"))
        plots.append(plot_motion_trails(results["per_episode"], out / "motion_trails.png"))
    except ImportError:
        print("plots skipped: matplotlib is not installed (pip install 'tempovla[plot]')")
    summary = summary_markdown(results, cfg, timings)
    (out / "SUMMARY.md").write_text(summary)
    print()
    print(table)
    print()
    print(f"wrote {out / 'eval.json'}, {out / 'eval.md'}, {out / 'SUMMARY.md'} and plots in {timings['total_s']:.0f} s")
    return results


def demo_budget(cfg: DemoConfig, data: Path) -> int | None:
    """The 1x step budget of the demo's evaluation: None (LIBERO's) or, under ``budget="data"``, LIBERO's rule applied
    to the longest generated demo."""
    if cfg.budget == "libero":
        return None
    from tempovla.eval.config import data_budget
    from tempovla.sim.env import MAX_STEPS

    budget, longest = data_budget(cfg.suite, data)
    print(
        f"      budget at 1x: {budget} steps (LIBERO's {MAX_STEPS[cfg.suite]}, scaled by the longest demo: {longest})"
    )
    return budget


def target_checks(results: dict, cfg: DemoConfig, total_s: float, budget_s: float) -> list[tuple[str, bool]]:
    """The demo's targets (issue text): (line, met) pairs for the speed-conditioned policy, read from held-out
    episodes (an overlap with the training data fails the check) and paired Model Ratios."""
    rows = {(r["policy"], r["speed"]): r for r in results["results"]}
    checks: list[tuple[str, bool]] = []
    seen = sum(r.get("train_eval_overlap") or 0 for r in results["results"] if r["policy"] == "tempo")
    unknown = any(r.get("train_eval_overlap") is None for r in results["results"] if r["policy"] == "tempo")
    checks.append(
        (
            "evaluated on held-out initial states: "
            + ("unknown (training data not readable)" if unknown else f"{seen} episodes overlap the training data"),
            not unknown and seen == 0,
        )
    )
    one = rows.get(("tempo", 1.0))
    rate = one["success_rate"] if one else 0.0
    ci = one["success_ci"] if one else (0.0, 0.0)
    target = 0.70 if cfg.vision else 0.75
    checks.append(
        (
            f"success at 1x {100 * rate:.0f}% [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}] (target >= {100 * target:.0f}%)",
            rate >= target,
        )
    )
    for s in cfg.speeds:
        r = rows.get(("tempo", s))
        if s == 1.0 or not 0.5 <= s <= 1.5 or r is None:
            continue
        ratio = r["model_ratio_paired"]
        x = f"{format_speed(s)}x"
        if ratio is None:
            checks.append((f"{x}: no initial state succeeds at both 1x and {x}, paired Model Ratio undefined", False))
            continue
        off = ratio / s - 1.0
        checks.append(
            (
                f"{x}: paired Model Ratio {ratio:.2f} over {r['n_pairs']} pairs, {100 * off:+.0f}% off "
                "(target within 15%)",
                abs(off) <= 0.15,
            )
        )
    two = rows.get(("tempo", 2.0))
    if two is not None and one is not None:
        ratio = two["model_ratio_paired"]
        checks.append(
            (
                f"2x: paired Model Ratio {'-' if ratio is None else f'{ratio:.2f}'} over {two['n_pairs']} pairs "
                f"(target >= 1.9), success {100 * two['success_rate']:.0f}% vs 1x {100 * rate:.0f}% "
                "(target >= 1x minus 5 points)",
                ratio is not None and ratio >= 1.9 and two["success_rate"] >= rate - 0.05,
            )
        )

    def speedup(row: dict) -> float:
        return row.get("realised_speedup") or 0.0

    dynamic = {r["condition"]: r for r in results["results"] if r["policy"] == "tempo" and r["speed"] == "dynamic"}
    kept = [r for r in dynamic.values() if one is not None and r["success_rate"] >= rate - 0.05]
    fastest = max(kept, key=speedup, default=None)
    if dynamic:
        found = (
            f"{fastest['condition']}, realised speed-up {speedup(fastest):.2f}x (target >= 2x)"
            if fastest
            else "none (every scheduled row lost more than 5 points)"
        )
        checks.append(
            (f"fastest scheduled row within 5 points of 1x: {found}", fastest is not None and speedup(fastest) >= 2.0)
        )
    dyn = dynamic.get("phase")
    if dyn is None:
        checks.append(("dynamic (phase) row missing", False))
    else:
        speedup = dyn.get("realised_speedup")
        ok_success = one is not None and dyn["success_rate"] >= rate - 0.10
        checks.append(
            (
                f"dynamic (phase): success {100 * dyn['success_rate']:.0f}% vs 1x {100 * rate:.0f}% "
                f"(target >= 1x minus 10 points), budget {dyn.get('budget')} "
                f"(the 1x row's: {one.get('budget') if one else '-'})",
                ok_success and one is not None and dyn.get("budget") == one.get("budget"),
            )
        )
        checks.append(
            (
                f"dynamic (phase): realised speed-up {'-' if speedup is None else f'{speedup:.2f}x'} paired over "
                f"{dyn.get('n_pairs', 0)} initial states (target >= 1.1x)",
                speedup is not None and speedup >= 1.1,
            )
        )
    checks.append((f"wall time {total_s / 60:.1f} min (target <= {budget_s / 60:.0f} min)", total_s <= budget_s))
    return checks


def _budget_text(results: dict, cfg: DemoConfig) -> str:
    from tempovla.sim.env import LIBERO_LONGEST_DEMO, MAX_STEPS

    one = next((r for r in results["results"] if r["speed"] == 1.0), None)
    budget = one.get("budget") if one else None
    if cfg.budget == "libero" or budget == MAX_STEPS[cfg.suite]:
        return f"Step budget at 1x: {budget}, LIBERO's own for {cfg.suite}."
    return (
        f"Step budget at 1x: {budget} steps, LIBERO's rule applied to the generated demos (LIBERO's budget "
        f"{MAX_STEPS[cfg.suite]} is its longest human demo, {LIBERO_LONGEST_DEMO[cfg.suite]} steps, plus 10%; the "
        "same ratio times the longest generated demo), because the scripted demos are paced slower than LIBERO's. "
        "The success within LIBERO's own budget, from the same episodes, is in the second table."
    )


def summary_markdown(results: dict, cfg: DemoConfig, timings: dict) -> str:
    from tempovla.eval.report import markdown_table

    full = DemoConfig().with_vision() if cfg.vision else DemoConfig()
    full = full.with_absolute() if cfg.targets == "absolute" else full
    quick = cfg.train_steps < full.train_steps
    budget_s = (600.0 if quick else 1800.0) if cfg.vision else (300.0 if quick else 1200.0)
    checks = target_checks(results, cfg, timings["total_s"], budget_s)
    rows = {(r["policy"], r["speed"]): r for r in results["results"]}
    base = rows.get(("baseline", 1.0))
    lines = [
        "# tempovla demo",
        "",
        f"Suite {cfg.suite}, tasks {list(cfg.tasks)}, {cfg.demos_per_task} generated demos per task, "
        f"preset {cfg.preset!r} ({cfg.conditioning} conditioning), {cfg.train_steps} training steps per policy, "
        f"{cfg.eval_episodes_per_task} evaluation episodes per task and condition, on LIBERO's fixed initial states "
        f"0-{cfg.eval_episodes_per_task - 1} (the demos start from fresh placements; 10 settle steps first). "
        f"Wall time {timings['total_s']:.0f} s (generate {timings['generate_s']:.0f} s, "
        f"train {timings['train_s']:.0f} s, eval {timings['eval_s']:.0f} s). "
        f"Command: `tempovla demo{' --vision' if cfg.vision else ''}{' --quick' if quick else ''}"
        f"{' --targets absolute' if cfg.targets == 'absolute' else ''}`. "
        + (
            f"Actions are absolute targets (`tempovla targets`), executed by `--controller {cfg.controller}`. "
            if cfg.targets == "absolute"
            else ""
        )
        + (
            "The policies read the two cameras and the robot's hand pose and gripper only."
            if cfg.vision
            else "The policies read the simulator's object poses (a testbed, not a policy a robot could run)."
        ),
        "",
        _budget_text(results, cfg),
        "",
        markdown_table(results),
        "",
        "Targets of the speed-conditioned policy ('tempo'):",
        "",
        *[f"- [{'x' if met else ' '}] {line}" for line, met in checks],
        "",
    ]
    if base:
        lines += [
            f"The single-speed baseline (trained on 1x only) succeeds in {100 * base['success_rate']:.0f}% at 1x.",
            "",
        ]
    lines += [
        "![success and Model Ratio](eval_speed.png)",
        "",
        "![dynamic schedule](eval_dynamic.png)",
        "",
        "![motion trails](motion_trails.png)",
        "",
    ]
    return "\n".join(lines)
