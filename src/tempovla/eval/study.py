"""The paper's LIBERO study on this machine: Table 2 (speed-integration schemes), Table 3 (training speed ranges),
Table 6 (extreme speeds), and the phase scheduler against fixed speeds.

Every block is one ``tempovla generate`` (shared, resumable), one ``tempovla train`` per policy (two at a time) and
one ``tempovla eval`` per policy at the speeds it was trained on; the results JSON of each eval lands in
``OUT/<block>/<policy>.json`` and a combined markdown table in ``OUT/STUDY.md``. Finished runs and evals are reused,
and an eval interrupted mid-sweep resumes from its episodes log, so an interrupted study picks up where it stopped.
Evaluation follows the held-out protocol of ``tempovla eval`` (fixed initial states that the generated demos never
started from, LIBERO's settle steps and budgets).

Usage (the figures in docs/RESULTS.md come from this command line, written beside each table):

    tempovla study run --blocks table2 --suite libero_object --tasks 0,1,2,3,4 --demos 10 \\
        --steps 4000 --episodes 4 --out runs/study

Several suites (``--suite libero_spatial,libero_object,libero_goal,libero_10``, or ``all``): each suite is a study of
its own under ``OUT/<suite>/`` (its data, one policy per suite and block entry, its evals), run one suite after the
other, and ``OUT/STUDY.md`` lays each block out as the paper does: a success column per suite with its interval, the
average over suites, Steps, the paired Model Ratio and the Data Ratio, with ``OUT/<block>.png`` (success and the
paired Model Ratio against the speed, a line per suite; needs the plot extra), then the wall time and core-hours per
suite (``OUT/study_timings.json``; each suite's STUDY.md ends with its own, by stage, from ``stage_times.json``,
which every run of the study adds to) and the core-hours per block (each training's and each eval's own process time
in ``OUT/<suite>/job_times.json``).
A second training seed on the same demos: ``--seed 1 --data-seed 0 --out OTHER``, with each
``OTHER/<suite>/data_<suite>`` a link to the first study's (generation finds its files done) or made again (every demo
is a pure function of its seed); ``--pool FIRST`` (run again once both are done: nothing is re-run) lays the blocks out
over both seeds' episodes in ``OUT/STUDY_pooled.md`` (each cell over 2 x its episodes, a paired Model Ratio over the
pairs within each training), and ``tempovla compare A.json:P+B.json:P`` pairs the two seeds' evals.
Policies train on the goal state (``--state-keys auto``: libero_10's tasks span eight scenes whose flat states
differ in width, and on the other suites it ties or wins against the flat state). ``--budget data`` evaluates under
LIBERO's budget rule applied to the generated demos (``tempovla.eval.config.pace_matched_budget``; the results then
also give the success within LIBERO's own budget).
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from collections.abc import Sequence
from pathlib import Path

from tempovla.common import write_json_atomic, write_text_atomic
from tempovla.eval.demo import run_cli, wait_all
from tempovla.eval.metrics import aggregate
from tempovla.sim.goal_state import expand_state_keys

SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
#: the seconds a suite's study spends per stage (``run_suite``'s timings, summed in ``stage_times.json``)
STAGES = ("generate_s", "train_s", "eval_s")

#: policy name -> (training speeds, conditioning); every block evaluates each policy at its own training speeds.
BLOCKS: dict[str, dict[str, tuple[str, str]]] = {
    # Table 2: three ways to inject the speed, same speed set {0.75, 1, 1.25, 1.5}
    "table2": {
        "text": ("0.75,1,1.25,1.5", "text"),
        "modulation": ("0.75,1,1.25,1.5", "modulation"),
        "soft_prompt": ("0.75,1,1.25,1.5", "soft_prompt"),
    },
    # Table 3: the single-speed baseline and three training ranges
    "table3": {
        "baseline": ("1", "text"),
        "range_0.75-1.5": ("0.75,1,1.25,1.5", "text"),
        "range_0.5-2_by_0.5": ("0.5,1,1.5,2", "text"),
        "range_0.5-2_by_0.25": ("0.5,0.75,1,1.25,1.5,1.75,2", "text"),
    },
    # Table 6: one policy on the extreme range
    "table6": {"wide": ("0.25,0.5,0.75,1,1.5,2,2.5,3,4", "text")},
    # controller co-tuning (beyond the paper): a {0.5 ... 3} policy, run again with --controller wide / matched
    "cotune": {"to_3x": ("0.5,0.75,1,1.5,2,2.5,3", "text")},
}


#: the state a suite's policies train on under ``--state-keys auto``: the goal state (``tempovla.sim.goal_state``,
#: the same 56 numbers in every scene) everywhere. libero_10 needs it (its ten tasks use eight scenes whose flat
#: states differ in width, 29-89 numbers, which one state-only policy cannot mix); on the other three it ties or wins
#: against the flat scene state, paired on held-out states with only the state changed (docs/policy.md, *The goal
#: state instead of the flat scene state*): libero_goal +13 [+3, +23], libero_spatial 0 [-6, +6], libero_object
#: 0 [-4, +3] (and +7 [+1, +13] within LIBERO's 280 steps).
AUTO_STATE_KEYS = dict.fromkeys(SUITES, "goal")


def state_keys_for(suite: str, choice: str) -> str | None:
    """The ``tempovla train --state-keys`` value of a suite's policies (None: train's default flat state)."""
    if choice == "auto":
        return AUTO_STATE_KEYS.get(suite)
    return None if choice == "flat" else choice


def trained(run: Path, steps: int) -> bool:
    return (run / "checkpoints" / f"step_{steps:06d}").is_dir()


def run_study(args: argparse.Namespace, command: str) -> None:
    """``tempovla study run``: every suite's study (``run_suite``) and, over several suites or with ``--pool``, the
    tables across them; ``command`` is the command line, recorded in the STUDY.md files."""
    blocks = [b.strip() for b in args.blocks.split(",") if b.strip()]
    for b in blocks:
        if b not in BLOCKS:
            raise ValueError(f"unknown block {b!r}; expected one of {', '.join(BLOCKS)}")
    suites = list(SUITES) if args.suite == "all" else [x.strip() for x in args.suite.split(",") if x.strip()]
    for suite in suites:
        if suite not in SUITES:
            raise ValueError(f"unknown suite {suite!r}; expected one of {', '.join(SUITES)} or all")
    pooled = [Path(args.out)] + [Path(x.strip()) for x in (args.pool or "").split(",") if x.strip()]
    for other in pooled[1:]:
        if not other.is_dir():
            raise ValueError(f"--pool {other}: no such study folder")
    if len(suites) == 1 and not args.pool:
        run_suite(args, suites[0], blocks, Path(args.out), command)
        return
    timings = {}
    for suite in suites:
        print(f"== {suite}", flush=True)
        timings[suite] = run_suite(args, suite, blocks, Path(args.out) / suite, command)
    write_suites_tables(Path(args.out), suites, blocks, timings, command, args.parallel)
    if args.pool:
        write_pooled_tables(pooled, suites, blocks, command)


def generate_command(args: argparse.Namespace, suite: str, data: Path) -> list[str]:
    """The ``tempovla generate`` arguments of a suite's demos: ``--data-seed`` when given, else ``--seed``."""
    data_seed = args.seed if args.data_seed is None else args.data_seed
    gen = ["generate", "--suite", suite, "--episodes-per-task", str(args.demos), "--tasks", args.tasks]
    gen += ["--out", str(data), "--workers", str(args.parallel), "--seed", str(data_seed)]
    return gen + (["--max-attempts", str(args.max_attempts)] if args.max_attempts else [])


def selected_policies(args: argparse.Namespace, blocks: list[str]) -> dict[str, list[str]]:
    """``{block: [policy names]}`` of ``--policies`` (default: every policy of the blocks), in the blocks' order; an
    unknown name is a one-line error."""
    chosen = [name for b in blocks for name in BLOCKS[b]]
    wanted = [p.strip() for p in args.policies.split(",") if p.strip()] if args.policies else chosen
    for name in wanted:
        if name not in chosen:
            raise ValueError(f"unknown policy {name!r} for blocks {args.blocks!r}; expected one of {', '.join(chosen)}")
    return {block: [n for n in BLOCKS[block] if n in wanted] for block in blocks}


def refuse_other_runs(out: Path, data: Path, state_keys: str, runs: list[tuple[str, str]]) -> None:
    """Refuse a run folder under ``out`` trained on other data or state keys: a folder of another suite's study (or
    state) would otherwise be silently reused."""
    wanted_keys = list(expand_state_keys(state_keys.split(","))) if state_keys else []
    for block, name in runs:
        cfg = out / block / name / "config.json"
        if not cfg.is_file():
            continue
        saved = json.loads(cfg.read_text())["train"]
        if Path(saved["data"]).resolve() != data.resolve():
            raise ValueError(f"{cfg.parent} was trained on other data than {data}: choose another --out")
        if list(saved.get("state_keys") or []) != wanted_keys:
            raise ValueError(
                f"{cfg.parent} was trained on state keys {saved.get('state_keys') or 'flat'}, not "
                f"{state_keys or 'flat'}: choose another --out or --state-keys"
            )


def train_command(
    args: argparse.Namespace, data: Path, run: Path, speeds: str, conditioning: str, state_keys: str
) -> list[str]:
    """The ``tempovla train`` arguments of one study policy: resumed from its last checkpoint, or started afresh
    (a folder killed before its first checkpoint is removed)."""
    cmd = ["train", "--preset", args.preset, "--data", str(data), "--speeds", speeds, "--conditioning", conditioning]
    cmd += ["--steps", str(args.steps), "--seed", str(args.seed), "--threads", "1", "--no-progress"]
    cmd += ["--save-every", "1000"]
    cmd += ["--state-keys", state_keys] if state_keys else []
    saved = sorted((run / "checkpoints").glob("step_*")) if run.exists() else []
    if run.exists() and not saved:  # killed before its first checkpoint: nothing to resume
        shutil.rmtree(run)
    cmd += ["--resume", str(run)] if saved else ["--out", str(run)]
    return cmd


def eval_command(
    args: argparse.Namespace,
    suite: str,
    run: str,
    speeds: str,
    result: Path,
    workers: int,
    max_steps: int | None,
) -> list[str]:
    """The ``tempovla eval`` arguments of one study policy (``run``: ``name=folder``); an eval killed mid-sweep
    continues from its episodes log (``<json stem>.episodes.jsonl``)."""
    cmd = ["eval", "--run", run, "--suite", suite, "--speeds", speeds]
    cmd += ["--tasks", args.tasks, "--episodes-per-task", str(args.episodes), "--seed", str(args.seed)]
    cmd += ["--controller", args.controller, "--json", str(result)]
    cmd += ["--resume", "--backend", args.backend]
    cmd += ["--ray-address", args.ray_address] if args.ray_address else []
    cmd += ["--workers", str(workers)]
    cmd += ["--scheduler", "phase"] if args.phase else []
    cmd += ["--max-steps", str(max_steps)] if max_steps else []
    return cmd


def run_suite(
    args: argparse.Namespace, suite: str, blocks: list[str], out: Path, command: str = ""
) -> dict[str, float]:
    """One suite's study in ``out`` (generate, train, evaluate, its STUDY.md, which records ``command``); its
    stages' wall seconds."""
    t0 = time.perf_counter()
    data = out / f"data_{suite}"
    gen = generate_command(args, suite, data)
    state_keys = state_keys_for(suite, args.state_keys)
    selected = selected_policies(args, blocks)
    jobs = [(b, name, *BLOCKS[b][name]) for b in blocks for name in selected[b]]
    refuse_other_runs(out, data, state_keys, [(block, name) for block, name, _, _ in jobs])
    print(f"generating {args.demos} demos per task into {data}", flush=True)
    log = out / "logs" / "generate.log"
    wait_all({"generate": (run_cli(gen, log), log)})
    timings = {"generate_s": time.perf_counter() - t0}
    max_steps = None
    if args.budget == "data":
        from tempovla.eval.config import data_budget

        max_steps, _ = data_budget(suite, data)
        print(f"1x step budget {max_steps} (LIBERO's rule on the generated demos)", flush=True)
    t1 = time.perf_counter()

    suffix = "" if args.controller == "default" else f"_{args.controller}"
    # each process's own wall seconds and the cores it held, for the per-block core-hours (job_times.json)
    job_s: dict[str, tuple[float, int]] = {}
    started: dict[str, float] = {}
    cores: dict[str, int] = {}

    def record(ended: dict[str, float]) -> None:
        job_s.update({key: (end - started[key], cores[key]) for key, end in ended.items()})

    for i in range(0, len(jobs), args.parallel):
        procs = {}
        for block, name, speeds, cond in jobs[i : i + args.parallel]:
            run = out / block / name
            if trained(run, args.steps):
                continue
            cmd = train_command(args, data, run, speeds, cond, state_keys)
            log = out / "logs" / f"train_{block}_{name}.log"
            print(f"training {block}/{name} on speeds {speeds} ({cond})", flush=True)
            key = f"train {block}/{name}"
            started[key], cores[key] = time.perf_counter(), 1
            procs[key] = (run_cli(cmd, log), log)
        record(wait_all(procs))
    timings["train_s"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    for i in range(0, len(jobs), args.parallel):
        procs = {}
        batch = jobs[i : i + args.parallel]
        for block, name, speeds, _ in batch:
            result = out / block / f"{name}{suffix}.json"
            if result.is_file():
                continue
            workers = max(1, args.parallel // len(batch))  # a lone eval gets every core
            cmd = eval_command(args, suite, f"{name}={out / block / name}", speeds, result, workers, max_steps)
            log = out / "logs" / f"eval_{block}_{name}{suffix}.log"
            print(f"evaluating {block}/{name} at {speeds}", flush=True)
            key = f"eval {block}/{name}{suffix}"
            started[key], cores[key] = time.perf_counter(), workers
            procs[key] = (run_cli(cmd, log), log)
        record(wait_all(procs))
    timings["eval_s"] = time.perf_counter() - t2

    lines = [f"# tempovla study ({suite}, tasks {args.tasks})", "", f"Command: `{command}`", ""]
    for block in blocks:
        lines += [f"## {block}", ""]
        for name in selected[block]:
            lines += [f"### {name}{suffix}", "", (out / block / f"{name}{suffix}.md").read_text().strip(), ""]
    timings = add_stage_times(out / "stage_times.json", timings, args.parallel)
    lines.append(stage_times(timings))
    per_job = add_job_times(out / "job_times.json", job_s)
    lines += ["", block_times_line(per_job, blocks)]
    write_text_atomic(out / f"STUDY{suffix}.md", "\n".join(lines) + "\n")
    summary = {
        block: {
            name + suffix: json.loads((out / block / f"{name}{suffix}.json").read_text())["results"]
            for name in selected[block]
        }
        for block in blocks
    }
    write_json_atomic(out / f"study{suffix}.json", summary)
    print(f"wrote {out / f'STUDY{suffix}.md'} and {out / f'study{suffix}.json'}")
    return timings


def suite_results(out: Path | Sequence[Path], suite: str, block: str, name: str) -> list[dict] | None:
    """The result rows of one suite's eval of a block's policy (``OUT/<suite>/<block>/<name>.json``); None before
    that eval has run. Several studies (training seeds of the same blocks): the rows of their episodes pooled
    (``pooled_results``), None until every one of them has that eval."""
    outs = [out] if isinstance(out, Path) else list(out)
    paths = [o / suite / block / f"{name}.json" for o in outs]
    if not all(path.is_file() for path in paths):
        return None
    docs = [json.loads(path.read_text()) for path in paths]
    return docs[0]["results"] if len(docs) == 1 else pooled_results(docs, name)


def pooled_results(docs: Sequence[dict], name: str) -> list[dict]:
    """One policy's result rows over several results JSONs of the same evaluation (training seeds): every
    episode aggregated again, at the first one's speeds, schedulers and Data Ratios. An episode pairs only with its
    own study's (the study's place joins its episode number in the pair key), so a paired Model Ratio is over the
    states that succeed at both conditions within one training."""
    first = docs[0]["results"]
    fixed = [r for r in first if r["condition"].startswith("fixed:")]
    schedulers = [r["condition"] for r in first if not r["condition"].startswith("fixed:")]
    data_ratios = {name: {r["speed"]: r["data_ratio"] for r in fixed}}
    episodes = [
        {**e, "episode": (i, e["episode"])}
        for i, doc in enumerate(docs)
        for e in doc["per_episode"]
        if e["policy"] == name
    ]
    return aggregate(episodes, [name], [r["speed"] for r in fixed], schedulers, data_ratios)


def suites_table(out: Path | Sequence[Path], suites: list[str], block: str, suffix: str = "") -> str:
    """One block laid out as the paper's tables: per (policy, condition) a success column per suite with its
    Wilson 95% interval, the average over the suites, Steps (mean over suites), the paired Model Ratio (mean over
    suites, with the pairs summed) and the Data Ratio (mean over suites)."""
    heads = " | ".join(suites)
    lines = [
        f"| policy | speed | {heads} | Avg. | Steps | paired Model Ratio (pairs) | Data Ratio |",
        "|---|---|" + "---|" * len(suites) + "---|---|---|---|",
    ]
    names = list(BLOCKS[block])
    for name in names:
        per_suite = {}
        for suite in suites:
            rows = suite_results(out, suite, block, name + suffix)
            if rows is not None:
                per_suite[suite] = {r["condition"]: r for r in rows}
        conditions = list(dict.fromkeys(c for rows in per_suite.values() for c in rows))
        for i, cond in enumerate(conditions):
            cells, rates, steps, ratios, pairs, data = [], [], [], [], 0, []
            for suite in suites:
                r = per_suite.get(suite, {}).get(cond)
                if r is None:
                    cells.append("-")
                    continue
                lo, hi = r["success_ci"]  # Wilson 95%, as eval wrote it
                cells.append(f"{100 * r['success_rate']:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]")
                rates.append(r["success_rate"])
                steps += [r["steps"]] if r["steps"] is not None else []
                if r["model_ratio_paired"] is not None:
                    ratios.append(r["model_ratio_paired"])
                    pairs += r["n_pairs"]
                data += [r["data_ratio"]] if r["data_ratio"] is not None else []
            speed = cond.split(":", 1)[1] + "x" if cond.startswith("fixed:") else f"dynamic ({cond})"
            avg = f"{100 * sum(rates) / len(rates):.1f}" if rates else "-"
            mean_steps = f"{sum(steps) / len(steps):.0f}" if steps else "-"
            ratio = f"{sum(ratios) / len(ratios):.2f} ({pairs})" if ratios else "-"
            data_ratio = f"{sum(data) / len(data):.2f}" if data else "-"
            lines.append(
                f"| {name if i == 0 else ''} | {speed} | {' | '.join(cells)} | {avg} | {mean_steps} | {ratio} "
                f"| {data_ratio} |"
            )
    return "\n".join(lines)


#: the paper's Table 6 (its Avg. over the four suites and its Model Ratio by speed), drawn beside ours in table6.png
PAPER_TABLE6 = {
    "speed": (0.25, 0.5, 1, 1.5, 2, 2.5, 3, 4),
    "success": (75.8, 92.8, 96.6, 96.6, 88.3, 72.8, 56.0, 34.3),
    "model_ratio": (0.28, 0.53, 1.00, 1.36, 1.60, 1.58, 1.54, 1.63),
}


#: the fewest pairs (states that succeed at 1x and at the speed) a plotted paired Model Ratio stands on: one or two
#: pairs (libero_10's 2.4 at 1.25x on one) draw a line the table's ``(pairs)`` column would have flagged
MIN_PLOT_PAIRS = 3


def speed_curves(out: Path | Sequence[Path], suites: list[str], block: str) -> dict[str, dict[str, list[tuple]]]:
    """A block's fixed-speed rows for a plot: policy -> suite -> ``(speed, success %, Wilson low %, high %,
    paired Model Ratio or None)`` by increasing speed (None also under ``MIN_PLOT_PAIRS`` pairs); suites without
    that policy's results are left out."""
    curves: dict[str, dict[str, list[tuple]]] = {}
    for name in BLOCKS[block]:
        for suite in suites:
            rows = suite_results(out, suite, block, name)
            if rows is None:
                continue
            points = []
            # fixed-speed rows only: a scheduler's row has no commanded speed to put on the axis
            for r in sorted((r for r in rows if r["condition"].startswith("fixed:")), key=lambda r: r["speed"]):
                lo, hi = r["success_ci"]
                paired = r["model_ratio_paired"] if (r["n_pairs"] or 0) >= MIN_PLOT_PAIRS else None
                points.append((r["speed"], 100 * r["success_rate"], 100 * lo, 100 * hi, paired))
            curves.setdefault(name, {})[suite] = points
    return curves


def plot_suites(out: Path | Sequence[Path], suites: list[str], block: str) -> Path | None:
    """``OUT/<block>.png``: per policy of the block, success (with its 95% interval) and the paired Model Ratio
    against the commanded speed, a line per suite; None without the plot extra or without results. Several
    studies: their pooled rows, in the first one's ``<block>_pooled.png``."""
    try:
        import matplotlib
    except ImportError:
        print(f"no {block}.png: matplotlib is not installed (pip install -e '.[plot]')")
        return None
    curves = speed_curves(out, suites, block)
    if not curves:
        return None
    from tempovla.eval.report import error_bars, save_figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(curves), figsize=(4.5 * len(curves), 7), squeeze=False)
    for col, (name, per_suite) in enumerate(curves.items()):
        ax_sr, ax_mr = axes[0][col], axes[1][col]
        top = max(p[0] for points in per_suite.values() for p in points)
        for suite, points in per_suite.items():
            speeds = [p[0] for p in points]
            sr = [p[1] for p in points]
            err = error_bars(sr, [p[2] for p in points], [p[3] for p in points])
            ax_sr.errorbar(speeds, sr, yerr=err, fmt="o-", capsize=3, label=suite)
            paired = [(p[0], p[4]) for p in points if p[4] is not None]
            if paired:
                ax_mr.plot(*zip(*paired, strict=True), "o-", label=suite)
        if block == "table6":
            paper = PAPER_TABLE6
            ax_sr.plot(paper["speed"], paper["success"], "x:", color="gray", label="paper (Avg. of four suites)")
            ax_mr.plot(paper["speed"], paper["model_ratio"], "x:", color="gray", label="paper (Model Ratio)")
        ax_mr.plot([0, top * 1.05], [0, top * 1.05], "k--", lw=1, label="ideal (ratio = speed)")
        ax_sr.set(title=f"{block} / {name}", xlabel="commanded speed", ylabel="success (%), 95% interval")
        ax_sr.set_ylim(0, 102)
        ax_mr.set(xlabel="commanded speed", ylabel=f"paired Model Ratio (>= {MIN_PLOT_PAIRS} pairs)")
        ax_sr.legend(fontsize=8)
        ax_mr.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, out / f"{block}.png" if isinstance(out, Path) else out[0] / f"{block}_pooled.png")


def add_stage_times(path: Path, run: dict[str, float], parallel: int) -> dict[str, float]:
    """Add one run's stage seconds to a suite's totals in ``path`` (a resumed study's stages add up) and return them.

    ``core_s`` sums each run's wall time times its ``--parallel`` (the one-thread processes it ran side by side).
    """
    prior = json.loads(path.read_text()) if path.is_file() else {}
    total = {stage: prior.get(stage, 0.0) + seconds for stage, seconds in run.items()}
    total["core_s"] = prior.get("core_s", 0.0) + sum(run.values()) * parallel
    total["runs"] = prior.get("runs", 0) + 1
    write_json_atomic(path, total)
    return total


def add_job_times(path: Path, run: dict[str, tuple[float, int]]) -> dict[str, dict[str, float]]:
    """Add one run's per-process seconds (``{"train <block>/<name>": (seconds, cores)}``, likewise ``eval``) to a
    suite's totals in ``path``; returns ``{job: {"s": seconds, "core_s": seconds x cores}}`` over every run.

    A job resumed in a later run adds its second part; a job a run found done adds nothing.
    """
    prior = json.loads(path.read_text()) if path.is_file() else {}
    total = {job: dict(t) for job, t in prior.items()}
    for job, (seconds, cores) in run.items():
        t = total.setdefault(job, {"s": 0.0, "core_s": 0.0})
        t["s"] += seconds
        t["core_s"] += seconds * cores
    write_json_atomic(path, total)
    return total


def block_core_s(per_job: dict[str, dict[str, float]], block: str) -> dict[str, float]:
    """A block's core-seconds by stage, from a suite's ``job_times.json`` (its trainings and its evals, every
    controller preset)."""
    spent = {"train": 0.0, "eval": 0.0}
    for job, t in per_job.items():
        stage, _, rest = job.partition(" ")
        if rest.split("/", 1)[0] == block and stage in spent:
            spent[stage] += t["core_s"]
    return spent


def block_times_line(per_job: dict[str, dict[str, float]], blocks: list[str]) -> str:
    """One sentence: each block's training and evaluation core-hours (generation is shared by the blocks)."""
    parts = []
    for block in blocks:
        spent = block_core_s(per_job, block)
        parts.append(f"{block} {spent['train'] / 3600:.2f} (train) + {spent['eval'] / 3600:.2f} (eval)")
    return "Core-hours per block, from each process's own wall time x its cores: " + "; ".join(parts) + "."


def stage_times(totals: dict[str, float]) -> str:
    """A suite's wall time by stage and the core-hours it can have held, summed over the runs that built it."""
    listed = ", ".join(f"{k.removesuffix('_s')} {totals[k]:.0f} s" for k in STAGES)
    return (
        f"Wall time {sum(totals[k] for k in STAGES):.0f} s ({listed}) over {totals['runs']} run(s) of this study; "
        f"at most {totals['core_s'] / 3600:.2f} core-hours (each run's wall time x its --parallel)."
    )


def write_suites_tables(
    out: Path, suites: list[str], blocks: list[str], timings: dict, command: str, parallel: int = 2
) -> None:
    """``OUT/STUDY.md``: every block across the suites, then the wall time and core-hours of each suite's stages
    and of each block (``block_table``)."""
    lines = [f"# tempovla study across {', '.join(suites)}", "", f"Command: `{command}`", ""]
    for block in blocks:
        lines += [f"## {block}", "", suites_table(out, suites, block), ""]
        figure = plot_suites(out, suites, block)
        lines += [f"![{block}: success and paired Model Ratio per suite]({figure.name})", ""] if figure else []
    lines += ["| suite | generate (s) | train (s) | eval (s) | wall (min) | core-hours (at most) |"]
    lines.append("|---|---:|---:|---:|---:|---:|")
    for suite in suites:
        t = timings[suite]
        cells = " | ".join(f"{t[k]:.0f}" for k in STAGES) + f" | {sum(t[k] for k in STAGES) / 60:.1f}"
        lines.append(f"| {suite} | {cells} | {t['core_s'] / 3600:.2f} |")
    note = "Summed over the runs that built each suite; core-hours: each run's wall time x its --parallel, at most."
    lines += ["", note, "", block_table(out, suites, blocks, parallel), ""]
    write_text_atomic(out / "STUDY.md", "\n".join(lines))
    write_json_atomic(out / "study_timings.json", timings)
    print(f"wrote {out / 'STUDY.md'}")


def write_pooled_tables(outs: list[Path], suites: list[str], blocks: list[str], command: str) -> None:
    """``OUT/STUDY_pooled.md``: every block across the suites over several studies' episodes together (training
    seeds of the same blocks), each cell's interval over all of them; figures ``OUT/<block>_pooled.png``."""
    lines = [f"# tempovla study across {', '.join(suites)}, pooled over {', '.join(map(str, outs))}", ""]
    lines += [f"Command: `{command}`", ""]
    for block in blocks:
        lines += [f"## {block}", "", suites_table(outs, suites, block), ""]
        figure = plot_suites(outs, suites, block)
        lines += [f"![{block}, pooled: success and paired Model Ratio per suite]({figure.name})", ""] if figure else []
    write_text_atomic(outs[0] / "STUDY_pooled.md", "\n".join(lines))
    print(f"wrote {outs[0] / 'STUDY_pooled.md'}")


def block_table(out: Path, suites: list[str], blocks: list[str], parallel: int) -> str:
    """Per block, its core-hours over the suites (trainings, evals; from each suite's ``job_times.json``) and the
    minutes they come to on ``parallel`` busy cores; generation, shared by every block, is in the suite table."""
    per_suite = {}
    for suite in suites:
        path = out / suite / "job_times.json"
        per_suite[suite] = json.loads(path.read_text()) if path.is_file() else {}
    lines = [
        f"| block | train (core-h) | eval (core-h) | core-hours | minutes on {parallel} cores |",
        "|---|---:|---:|---:|---:|",
    ]
    for block in blocks:
        spent = [block_core_s(jobs, block) for jobs in per_suite.values()]
        train, evals = sum(x["train"] for x in spent), sum(x["eval"] for x in spent)
        total = train + evals
        lines.append(
            f"| {block} | {train / 3600:.2f} | {evals / 3600:.2f} | {total / 3600:.2f} | {total / parallel / 60:.1f} |"
        )
    missing = [s for s, jobs in per_suite.items() if not jobs]
    lines.append("")
    lines.append(
        "Each process's own wall time x the cores it held (one per training, its workers per eval), summed over the "
        "suites and the runs that built them; the minutes assume the cores kept busy."
        + (f" No per-process times for {', '.join(missing)} (run before they were kept)." if missing else "")
    )
    return "\n".join(lines)


def _f(value, spec: str = ".2f") -> str:
    return "-" if value is None else format(value, spec)


def folder_table(folder: Path, policies: list[str] | None = None) -> str:
    """One markdown table of a study block from its results JSONs (``OUT/<block>/*.json``, or ``policies`` in this
    order): per policy and speed, success with its Wilson 95% interval, steps, the paper's Model Ratio, the paired
    one, Data Ratio, budget (``tempovla study table``)."""
    files = sorted(folder.glob("*.json"))  # the episodes logs are .jsonl
    if policies:
        files = [folder / f"{name}.json" for name in policies]
    lines = [
        "| policy | speed | success (%) [95% CI] | steps | Model Ratio | paired (pairs) | Data Ratio | budget |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for path in files:
        res = json.loads(path.read_text())
        for i, r in enumerate(res["results"]):
            speed = f"{r['speed']:g}x" if r["speed"] != "dynamic" else f"dynamic ({r['condition']})"
            lo, hi = r["success_ci"]
            paired = "-" if r["model_ratio_paired"] is None else f"{r['model_ratio_paired']:.2f} ({r['n_pairs']})"
            lines.append(
                f"| {r['policy'] if i == 0 else ''} | {speed} | {100 * r['success_rate']:.0f} [{100 * lo:.0f}, "
                f"{100 * hi:.0f}] | {_f(r['steps'], '.0f')} | {_f(r['model_ratio'])} | {paired} | "
                f"{_f(r['data_ratio'])} | {r['budget']} |"
            )
    return "\n".join(lines)
