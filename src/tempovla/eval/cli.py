"""``tempovla eval``: evaluate trained policies across speeds and schedulers. Standard-library imports only here."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _policies(runs: list[str], served: list[str] | None = None) -> dict[str, str]:
    """``--run PATH`` or ``--run NAME=PATH``, and ``--policy NAME=ws://HOST:PORT`` -> {name: path or url}; a run's
    name defaults to its folder's name."""
    out: dict[str, str] = {}
    for spec in runs:
        name, sep, path = spec.partition("=")
        if not sep:
            name, path = Path(spec).name, spec
        if name in out:
            raise ValueError(f"two runs are named {name!r}; name them with --run NAME=PATH")
        out[name] = path
    for spec in served or ():
        name, sep, url = spec.partition("=")
        if not sep or not name or not url.startswith(("ws://", "wss://")):
            raise ValueError(f"--policy {spec!r}: expected NAME=ws://HOST:PORT (a policy served by tempovla serve)")
        if name in out:
            raise ValueError(f"two policies are named {name!r}")
        out[name] = url
    if not out:
        raise ValueError("nothing to evaluate: give --run RUN or --policy NAME=ws://HOST:PORT")
    return out


def _cmd_eval(args: argparse.Namespace) -> int:
    from tempovla.common import config_from_args, parse_speeds, write_json_atomic
    from tempovla.eval.evaluate import EvalConfig, evaluate, without_per_step
    from tempovla.eval.report import (
        markdown_table,
        plot_dynamic_speeds,
        plot_motion_trails,
        plot_speed_curves,
    )

    tasks = tuple(int(t) for t in args.tasks.split(",")) if args.tasks else None
    config = config_from_args(
        EvalConfig,
        args,
        speeds=parse_speeds(args.speeds) if args.speeds else (),
        schedulers=tuple(args.scheduler or ()),
        tasks=tasks,
        num_inference_steps=args.inference_steps,
        vlm_options=_vlm_options(args),
    )
    out = Path(args.json)
    log = episodes_log_path(out)
    if args.resume and not log.is_file():
        print(f"note: no episodes log at {log}; starting from the first episode")
    results = evaluate(
        _policies(args.run or [], args.policy),
        config,
        episodes_log=log,
        resume=args.resume,
        progress=not args.no_progress,
    )
    slim = without_per_step(results)
    write_json_atomic(out, slim)
    table = markdown_table(results)
    out.with_suffix(".md").write_text(table + "\n")
    print(table)
    try:
        plot_speed_curves(results, out.with_name(out.stem + "_speed.png"))
        plot_dynamic_speeds(results["per_episode"], out.with_name(out.stem + "_dynamic.png"))
        if args.videos:
            plot_motion_trails(results["per_episode"], Path(args.videos) / "motion_trails.png")
    except ImportError:
        print("plots skipped: matplotlib is not installed (pip install 'tempovla[plot]')")
    if args.videos:
        record_videos(results, config, Path(args.videos))
    print(f"wrote {out}, {out.with_suffix('.md')} (episodes: {log})")
    return 0


def episodes_log_path(results_json: Path) -> Path:
    """Where the episodes of a results JSON are logged as they finish: ``<stem>.episodes.jsonl`` beside it."""
    return results_json.with_name(results_json.stem + ".episodes.jsonl")


def record_videos(results: dict, config, folder: Path) -> list[dict]:
    """One mp4 per (policy, condition): the first evaluated task's first episode, re-run with the camera on."""
    import json
    import re

    from tempovla.eval.jobs import object_keys_of
    from tempovla.eval.video import record_episode

    firsts: dict[tuple[str, str], dict] = {}
    for e in results["per_episode"]:
        firsts.setdefault((e["policy"], e["condition"]), e)
    records = []
    for (policy, condition), e in firsts.items():
        if str(e["run"]).startswith(("ws://", "wss://")):
            print(f"video of {policy} {condition} skipped: a served policy is not re-run for a video (yet)")
            continue
        if condition.startswith("vlm"):
            print(f"video of {policy} {condition} skipped: a VLM schedule is not reproducible by a re-run")
            continue
        label = re.sub(r"[^A-Za-z0-9.]+", "_", condition).strip("_")
        name = f"{policy}_{label}_task{e['task']}_ep{e['episode']}.mp4"
        rec = record_episode(
            e["run"],
            suite=e["suite"],
            task=e["task"],
            episode=e["episode"],
            condition=condition,
            out=folder / name,
            seed=config.seed,
            execute_steps=config.execute_steps,
            num_inference_steps=config.num_inference_steps,
            max_steps=config.max_steps,
            controller=config.controller,
            settle_steps=config.settle_steps,
            obs_names=config.obs_names,
            object_keys=object_keys_of(e["suite"], e["task"]) if condition in config.schedulers else (),
        )
        same = rec["success"] == e["success"] and rec["steps"] == e["steps"]
        rec.update({"policy": policy, "condition": condition, "matches_eval": same})
        records.append(rec)
        note = "" if same else f" (the evaluation had success={e['success']}, {e['steps']} steps)"
        print(f"video {rec['video']}: success={rec['success']}, {rec['steps']} steps{note}")
    (folder / "videos.json").write_text(json.dumps(records, indent=1))
    return records


def _vlm_options(args: argparse.Namespace) -> dict:
    opts = {}
    for key in ("vlm_base_url", "vlm_model", "vlm_every", "vlm_timeout", "vlm_prompt"):
        value = getattr(args, key, None)
        if value is not None:
            opts[
                {
                    "vlm_base_url": "base_url",
                    "vlm_model": "model",
                    "vlm_every": "every",
                    "vlm_timeout": "timeout",
                    "vlm_prompt": "prompt_file",
                }[key]
            ] = value
    if getattr(args, "vlm_async", False):
        opts["asynchronous"] = True
    if getattr(args, "vlm_grammar", False):
        opts["constrain"] = "grammar"
    return opts


def _cmd_demo(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from tempovla.eval.demo import DemoConfig, run_demo

    out = args.out or ("runs/demo_quick" if args.quick else "runs/demo")
    if args.out is None and args.vision:
        out = out.replace("runs/demo", "runs/demo_vision")
    if args.out is None and args.targets == "absolute":
        out = out.replace("runs/demo", "runs/demo_absolute")
    cfg = DemoConfig(out=out, workers=args.workers, seed=args.seed)
    cfg = cfg.with_vision() if args.vision else cfg
    cfg = cfg.with_absolute() if args.targets == "absolute" else cfg
    cfg = cfg.quick() if args.quick else cfg
    run_demo(replace(cfg, budget=args.budget) if args.budget else cfg)
    return 0


def _speeds(text: str) -> tuple[float, ...]:
    try:
        from tempovla.common import parse_speeds

        return parse_speeds(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def run_replay(args: argparse.Namespace) -> int:
    from tempovla.eval.replay import ReplayConfig, format_table, replay

    cfg = ReplayConfig(
        dataset=args.dataset,
        speeds=tuple(args.speeds),
        mode=args.mode,
        episodes=args.episodes,
        seed=args.seed,
        workers=args.workers,
        controller=args.controller,
    )
    import contextlib

    # LIBERO prints "[info] ..." lines on stdout while building suites; with --json, stdout carries one JSON object only
    with contextlib.redirect_stdout(sys.stderr) if args.json else contextlib.nullcontext():
        result = replay(cfg, show_progress=not (args.no_progress or args.json))
    if args.json:
        out = {k: v for k, v in result.items() if k != "per_episode" or args.per_episode}
        # failures always carry their reason, even without the per-episode rows
        out["failures"] = [
            {"file": r["file"], "episode": r["episode"], "speed": r["speed"], "reason": r["reason"]}
            for r in result["per_episode"]
            if not r["success"]
        ]
        json.dump(out, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(format_table(result))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the evaluation stage's commands to ``tempovla``, in help order."""
    _register_demo(sub)
    _register_eval(sub)
    _register_replay(sub)
    _register_compare(sub)
    _register_phases(sub)
    _register_study(sub)


def _register_demo(sub: argparse._SubParsersAction) -> None:
    d = sub.add_parser(
        "demo",
        help="the method end to end: generate, train tempo + baseline, evaluate, report",
        description="Generate a small libero_object dataset with the scripted experts, train a "
        "speed-conditioned policy and a single-speed baseline, evaluate both across speeds "
        "and with the phase scheduler, and write results, table, plots and SUMMARY.md.",
    )
    d.add_argument("--out", help="output folder (default runs/demo, with --quick runs/demo_quick)")
    d.add_argument("--quick", action="store_true", help="a smaller budget (a few minutes)")
    d.add_argument(
        "--vision",
        action="store_true",
        help="policies on the two cameras and proprioception only (about 30 minutes; default: the state policy)",
    )
    d.add_argument(
        "--targets",
        choices=("delta", "absolute"),
        default="delta",
        help="what the policies predict: the demos' delta commands (default) or the poses the hand should reach, "
        "trained on 0.5-3x and executed by the track_ff controller (evaluated up to 3x)",
    )
    d.add_argument("--workers", type=int, default=2, help="processes for generation and evaluation (default 2)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument(
        "--budget",
        default=None,
        help="step budget at 1x: data (LIBERO's rule, budget = its longest demo + 10%%, applied to the generated "
        "demos, which are paced slower than LIBERO's; the default) or libero (LIBERO's own; the default of --quick)",
    )
    d.set_defaults(func=_cmd_demo)


def _register_eval(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="evaluate policies across commanded speeds and schedulers (paper Tables 2, 3, 6)",
        description="Roll out each policy on the suite's fixed initial states (held out: tempovla generate records "
        "demos from fresh placements) at every speed and with every scheduler, under LIBERO's protocol (10 settle "
        "steps, the suite's budget; a fixed speed s < 1 gets ceil(B / s), everything else B); write the results JSON, "
        "a markdown table with 95% intervals and paired Model Ratios, and plots. Each finished episode is appended "
        "to <json stem>.episodes.jsonl, so --resume continues an interrupted sweep.",
    )
    p.add_argument(
        "--run",
        action="append",
        metavar="[NAME=]RUN",
        help="a `tempovla train` output folder (repeat for several policies)",
    )
    p.add_argument(
        "--policy",
        action="append",
        metavar="NAME=ws://HOST:PORT",
        help="a policy served by `tempovla serve`, evaluated exactly as a local run (repeatable; a bearer token is "
        "read from $TEMPOVLA_TOKEN; --backend process only)",
    )
    p.add_argument("--suite", default="libero_object", help="LIBERO suite (default %(default)s)")
    p.add_argument("--speeds", default="0.5,0.75,1,1.25,1.5", help="commanded speeds (default %(default)s)")
    p.add_argument(
        "--scheduler",
        action="append",
        metavar="SPEC",
        help="also evaluate a scheduler as a dynamic row: fixed:S, piecewise:0-40:1.5,40-:0.75, phase, vlm "
        "(repeatable)",
    )
    p.add_argument("--episodes-per-task", type=int, default=10, help="episodes per task (default %(default)s)")
    p.add_argument(
        "--first-episode",
        type=int,
        default=0,
        help="first fixed initial state (default 0). Demos of tempovla generate start from fresh placements, so "
        "every fixed state is unseen; data made with --init-states fixed is checked and any overlap is warned about",
    )
    p.add_argument("--tasks", help="comma-separated task indices (default: all)")
    p.add_argument("--execute-steps", type=int, default=5, help="actions executed per chunk, k (default %(default)s)")
    p.add_argument(
        "--inference-steps",
        type=int,
        default=10,
        help="Euler steps of the flow-matching sampler per chunk (default %(default)s)",
    )
    p.add_argument("--max-steps", type=int, help="step budget B at 1x (default: the suite's LIBERO budget)")
    p.add_argument("--settle-steps", type=int, default=10, help="LIBERO's no-op settle steps (default %(default)s)")
    p.add_argument("--workers", type=int, default=1, help="worker processes, or local Ray CPUs (default %(default)s)")
    p.add_argument(
        "--backend",
        default="process",
        choices=("process", "ray"),
        help="where episodes run: worker processes here, or Ray tasks (extra [ray]) (default %(default)s)",
    )
    p.add_argument("--ray-address", help="join this Ray cluster (default: start a local one with --workers CPUs)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="skip the episodes already in <json stem>.episodes.jsonl (same configuration only)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar (logs of background runs)")
    p.add_argument(
        "--obs-names",
        metavar="NAMING",
        help="the observation naming the simulator emits: tempovla, libero (LIBERO's released files: ee_pos, "
        "agentview_rgb as rendered, ...) or lerobot (observation.state, observation.images.image); default: each "
        "run's own, recorded by tempovla train from its data",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--controller",
        default="default",
        help="execution-side controller preset (default %(default)s; a policy of absolute targets: track_matched, "
        "track_ff or track_ahead, docs/control.md)",
    )
    p.add_argument(
        "--trace",
        action="store_true",
        help="keep each episode's per-step trace in the episodes log, for tempovla phases (time, failures per phase)",
    )
    p.add_argument(
        "--single-speed-everywhere",
        action="store_true",
        help="also run single-speed runs (baselines) at the other speeds; by default only at their training speed",
    )
    p.add_argument("--json", default="runs/eval.json", help="results JSON path (default %(default)s)")
    p.add_argument(
        "--videos",
        metavar="DIR",
        help="write an mp4 of each (policy, condition)'s first episode (re-run with the camera on) and the "
        "motion-trail figure into DIR",
    )
    g = p.add_argument_group("vlm scheduler")
    g.add_argument(
        "--vlm-base-url",
        help="OpenAI-compatible API root (default $TEMPOVLA_VLM_BASE_URL, then $OPENAI_BASE_URL, then api.openai.com)",
    )
    g.add_argument("--vlm-model", help="model name (default $TEMPOVLA_VLM_MODEL or gpt-4o)")
    g.add_argument("--vlm-every", type=int, help="ask every M chunks (default 2)")
    g.add_argument("--vlm-timeout", type=float, help="seconds before a request counts as a timeout")
    g.add_argument("--vlm-prompt", help="an edited copy of the shipped prompt file")
    g.add_argument("--vlm-async", action="store_true", help="never block the rollout on the VLM")
    g.add_argument("--vlm-grammar", action="store_true", help="constrain answers with a llama.cpp grammar")
    p.set_defaults(func=_cmd_eval)


def _register_replay(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser(
        "replay",
        help="re-time demonstrations and replay them open-loop (paper Table 1)",
        description="Re-time every demonstration at each speed, replay it from its stored initial state and report "
        "Data Ratio, success, motion error, controller gap and clipping per speed.",
    )
    r.add_argument("dataset", help="an HDF5 file or a folder of them")
    r.add_argument("--speeds", type=_speeds, default=(0.5, 0.75, 1.0, 1.25, 1.5, 2.0))
    r.add_argument("--mode", default="exact", help="exact or paper")
    r.add_argument("--episodes", type=int, default=None, help="at most this many demonstrations per file")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--workers", type=int, default=1)
    r.add_argument(
        "--controller",
        default="default",
        help="execution-side controller preset: default, wide, stiff, substep, matched; for absolute targets "
        "track, track2, track3, track_matched, track_ff, track_ahead (docs/control.md)",
    )
    r.add_argument("--json", action="store_true", help="print one JSON object on stdout instead of a table")
    r.add_argument("--per-episode", action="store_true", help="with --json, include the per-episode rows")
    r.add_argument("--no-progress", action="store_true")
    r.set_defaults(func=run_replay)


# --------------------------------------------------------------------------- tempovla compare, tempovla study
def _cmd_compare(args: argparse.Namespace) -> int:
    from tempovla.eval.compare import run

    print("\n".join(run(args.a, args.b, args.condition, args.within)))
    return 0


def _register_compare(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser(
        "compare",
        help="two arms' held-out episodes pair by pair: paired difference, exact McNemar p, paired speed ratio",
        description="Compare two arms (a policy at a condition: FILE[,FILE...]:POLICY[@CONDITION], the results JSON "
        "or episodes log of tempovla eval) on the episodes both ran: each arm's success with its Wilson interval, the "
        "paired difference with its 95%% interval, the discordant pairs and the exact McNemar p-value, and B's "
        "realised speed relative to A on the pairs both succeed. Replicates pool as ARM+ARM; @* pairs every "
        "condition, @fixed:* every fixed speed.",
    )
    c.add_argument("a", help="FILE[,FILE...]:POLICY (several files: their episodes together)")
    c.add_argument("b", help="FILE[,FILE...]:POLICY")
    c.add_argument("--condition", default="fixed:1", help="the arms' condition where they name none (* for all)")
    c.add_argument("--within", default="", help="also compare within these budgets (comma-separated steps)")
    c.set_defaults(func=_cmd_compare)


def _cmd_phases(args: argparse.Namespace) -> int:
    from tempovla.common import write_json_atomic
    from tempovla.eval.phases import phase_report, phase_table, plot_phase_time, traced_episodes

    report = phase_report(traced_episodes(*args.episodes.split(",")), reference=args.reference, policy=args.policy)
    table = phase_table(report)
    print(table)
    if args.json:
        write_json_atomic(Path(args.json), report)
        Path(args.json).with_suffix(".md").write_text(table + "\n")
    if args.plot:
        try:
            print(f"wrote {plot_phase_time(report, args.plot)}")
        except ImportError:
            print("note: no plot without matplotlib (pip install -e '.[plot]')", file=sys.stderr)
    return 0


def _register_phases(sub: argparse._SubParsersAction) -> None:
    f = sub.add_parser(
        "phases",
        help="where the time and the failures go: traced episodes split into task phases, per speed",
        description="Split each traced episode (tempovla eval --trace) into transit, approach, grasp, lift, carry, "
        "place and release; print the simulated seconds per phase against the reference condition over the paired "
        "successes, the fingers' and the controller's share, and the phase each failure departed from its "
        "reference episode in.",
    )
    f.add_argument(
        "episodes",
        help="FILE[,FILE...]: tempovla eval --json files (their episodes logs are read) or episodes logs, together",
    )
    f.add_argument("--reference", default="fixed:1", help="the condition compared with (default %(default)s)")
    f.add_argument("--policy", help="the policy to split (needed when the log holds several)")
    f.add_argument("--json", help="write the report here (and the table beside it, as .md)")
    f.add_argument("--plot", help="write the stacked time-per-phase bars here (png)")
    f.set_defaults(func=_cmd_phases)


def _cmd_study_run(args: argparse.Namespace) -> int:
    from tempovla.eval.study import run_study

    try:
        run_study(args, " ".join(["tempovla", *sys.argv[1:]]))
    except RuntimeError as exc:  # a failed stage: its name, its log and the log's tail, without a traceback
        print(exc, file=sys.stderr)
        return 1
    return 0


def _cmd_study_table(args: argparse.Namespace) -> int:
    from tempovla.eval.study import folder_table

    print(folder_table(Path(args.folder), args.policies.split(",") if args.policies else None))
    return 0


def _cmd_study_table1(args: argparse.Namespace) -> int:
    from tempovla.eval.table1 import run_table1

    run_table1(args.replays, plot_path=args.plot, json_path=args.json, tasks=args.per_task)
    return 0


def _register_study(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "study",
        help="the paper's tables: run the LIBERO study (Tables 2, 3, 6), lay out a block, pool Table 1",
        description="The paper's tables on this machine: `study run` generates, trains and evaluates each block's "
        "policies (resumable) and writes OUT/STUDY.md; `study table` lays one block's results out; `study table1` "
        "pools tempovla replay results over suites against the paper's Table 1.",
    )
    steps = s.add_subparsers(dest="study_command", metavar="STEP", required=True)
    r = steps.add_parser(
        "run",
        help="Tables 2, 3, 6 and the phase scheduler: generate, train, evaluate, STUDY.md",
        description="The paper's LIBERO study on this machine: Table 2 (speed-integration schemes), Table 3 "
        "(training speed ranges), Table 6 (extreme speeds), and the phase scheduler against fixed speeds. Each "
        "block is one tempovla generate, one tempovla train per policy and one tempovla eval per policy at its "
        "training speeds, results in OUT/<block>/<policy>.json and OUT/STUDY.md; finished work is reused.",
    )
    r.add_argument("--blocks", default="table2", help="comma-separated, of table2, table3, table6, cotune")
    r.add_argument(
        "--suite",
        default="libero_object",
        help="a suite, several comma-separated, or all (libero_spatial, libero_object, libero_goal, libero_10)",
    )
    r.add_argument("--budget", default="libero", choices=("libero", "data"), help="1x step budget rule of the evals")
    r.add_argument("--tasks", default="0,1,2,3,4")
    r.add_argument("--demos", type=int, default=10, help="generated demonstrations per task")
    r.add_argument("--max-attempts", type=int, help="generation attempts per task (default: generate's)")
    r.add_argument(
        "--state-keys",
        default="auto",
        help="policy state: auto (the goal state in every suite), flat (the flat scene state), goal, or train's "
        "comma-separated keys",
    )
    r.add_argument("--preset", default="tiny")
    r.add_argument("--steps", type=int, default=4000, help="training steps per policy")
    r.add_argument("--episodes", type=int, default=4, help="evaluation episodes per task and speed")
    r.add_argument(
        "--policies",
        help="comma-separated policy names of the blocks to run (default: all; e.g. to leave out one whose "
        "configuration another block already measured)",
    )
    r.add_argument("--phase", action="store_true", help="also evaluate each policy with the phase scheduler")
    r.add_argument("--controller", default="default", help="execution-side controller preset for the evals")
    r.add_argument("--parallel", type=int, default=2, help="trainings / evals run side by side")
    r.add_argument(
        "--backend",
        default="process",
        choices=("process", "ray"),
        help="where the evals' episodes run (tempovla eval --backend); with ray, --ray-address joins a cluster",
    )
    r.add_argument("--ray-address", help="an existing Ray cluster for the evals (with --backend ray)")
    r.add_argument("--seed", type=int, default=0, help="training and evaluation seed")
    r.add_argument(
        "--data-seed",
        type=int,
        help="generation seed (default: --seed); keep it at the first study's value to train a second seed on the "
        "same demos (its data folders linked into the new --out)",
    )
    r.add_argument("--out", default="runs/study")
    r.add_argument(
        "--pool",
        help="comma-separated other studies of the same blocks (other training seeds, evaluated on the same "
        "episodes): also lay each block out over --out's and their episodes together, in OUT/STUDY_pooled.md",
    )
    r.set_defaults(func=_cmd_study_run)
    t = steps.add_parser(
        "table",
        help="one markdown table of a study block from its results JSONs",
        description="One markdown table of a study block (OUT/<block>, as study run writes it): per policy and "
        "speed, success with its Wilson 95%% interval, steps, the paper's Model Ratio, the paired one, Data Ratio, "
        "budget.",
    )
    t.add_argument("folder", help="a study block's folder, e.g. runs/study/table3")
    t.add_argument("--policies", help="comma-separated, in this order (default: every results JSON, sorted)")
    t.set_defaults(func=_cmd_study_table)
    one = steps.add_parser(
        "table1",
        help="the paper's Table 1 for our data: tempovla replay results pooled over suites, against the paper",
        description="Several `tempovla replay --json` results side by side (one per suite), pooled as the paper "
        "pools its four suites, against the paper's Table 1: success (%%) with Wilson 95%% intervals per suite and "
        "speed. Every file must hold the same speeds, re-timing mode and seed.",
    )
    one.add_argument("replays", nargs="+", help="tempovla replay --json outputs, one per suite")
    one.add_argument("--plot", default=None, help="write the success-vs-speed figure here (needs the plot extra)")
    one.add_argument("--json", default=None, help="write the table as JSON here")
    one.add_argument("--per-task", action="store_true", help="also each file's successes per task and speed")
    one.set_defaults(func=_cmd_study_table1)
