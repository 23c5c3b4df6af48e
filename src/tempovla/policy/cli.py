"""``tempovla train``: the command line of the policy. Imports argparse and the stdlib only at module level, so
``tempovla --help`` stays fast; torch is loaded when a command runs."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

# (CLI option, config, field, type): every training option maps onto one frozen-config field.
_OPTIONS: tuple[tuple[str, str, str, Any, str], ...] = (
    ("--data", "train", "data", str, "HDF5 file or directory of demonstrations"),
    (
        "--speeds",
        "train",
        "speeds",
        str,
        "training speeds, comma-separated (default 0.5,0.75,1,1.25,1.5; '1' = the single-speed baseline)",
    ),
    ("--steps", "train", "steps", int, "total optimizer steps (the LR schedule spans them)"),
    ("--batch-size", "train", "batch_size", int, "global batch size (default 64)"),
    ("--lr", "train", "lr", float, "peak learning rate"),
    ("--min-lr", "train", "min_lr", float, "learning rate at the end of the cosine decay"),
    ("--warmup-steps", "train", "warmup_steps", int, "linear warm-up steps"),
    ("--weight-decay", "train", "weight_decay", float, "AdamW weight decay"),
    ("--grad-clip", "train", "grad_clip", float, "max gradient norm (default 1.0)"),
    ("--seed", "train", "seed", int, "seed of the initialization and of every re-timing draw"),
    ("--num-workers", "train", "num_workers", int, "DataLoader workers (results do not depend on it)"),
    ("--layout", "train", "layout", str, "action layout preset (default libero)"),
    ("--retime-mode", "train", "retime_mode", str, "exact (default) or paper (Algorithm 1 as written)"),
    (
        "--state-key",
        "train",
        "state_key",
        str,
        "observation key of the state vector (default state; falls back to the simulator states)",
    ),
    (
        "--state-keys",
        "train",
        "state_keys",
        str,
        "comma-separated observation keys the state is composed of, in order (e.g. ee_pos,ee_ori,gripper_states "
        "for LIBERO's released files), or goal: the robot and the objects and joints the task's goal names, the "
        "same layout in every LIBERO scene (tempovla generate's data; libero_10); instead of --state-key",
    ),
    ("--holdout", "train", "holdout", int, "hold out the last N demonstrations of each task"),
    ("--ema-decay", "train", "ema_decay", float, "save an EMA of the weights as the policy (default 0: none)"),
    ("--log-every", "train", "log_every", int, "steps between log lines"),
    ("--save-every", "train", "save_every", int, "steps between checkpoints (0: only at the end)"),
    ("--conditioning", "model", "conditioning", str, "text (default), modulation or soft_prompt"),
    ("--soft-prompt-tokens", "model", "soft_prompt_tokens", int, "P, soft-prompt tokens per speed anchor (default 8)"),
    ("--out-of-range", "model", "out_of_range", str, "a speed outside the training range: error (default) or clamp"),
    (
        "--image-keys",
        "model",
        "image_keys",
        str,
        "comma-separated camera keys (default none: a state-only policy; LIBERO's released files: agentview_rgb,"
        "eye_in_hand_rgb)",
    ),
    ("--image-encoder", "model", "image_encoder", str, "camera encoder: cnn (default) or resnet (preset vision)"),
    ("--encoder-size", "model", "encoder_size", int, "side the resnet encoder sees (preset vision: 64, from 128)"),
    ("--image-shift", "model", "image_shift", int, "random shift in training, pixels (preset vision: 4)"),
    ("--d-model", "model", "d_model", int, "token width"),
    ("--horizon", "model", "horizon", int, "actions per chunk (default 10)"),
    ("--time-sampling", "model", "time_sampling", str, "flow time distribution: beta (default) or uniform"),
    (
        "--history-lag",
        "model",
        "history_lag",
        int,
        "observation history: the policy also sees the state of this many executed steps ago (default 0: none)",
    ),
    (
        "--action-origin",
        "model",
        "action_origin",
        str,
        "absolute targets relative to the hand's position at each chunk's start, this observation key "
        "(robot0_eef_pos; layout eef_absolute_quat; default: world-frame targets)",
    ),
)
#: Options that may change when a run is resumed; any other explicit option must match the saved run.
_RESUMABLE = {"steps"}


def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``tempovla train`` (shared with ``python -m tempovla.policy.train``)."""
    parser.add_argument("--out", help="run directory to create (checkpoints, config.json, log.jsonl)")
    parser.add_argument("--resume", metavar="RUN", help="continue this run from its latest checkpoint, bit-exactly")
    parser.add_argument("--preset", default="small", help="tiny, small (default), vision or paper")
    for flag, _, _, typ, text in _OPTIONS:
        parser.add_argument(flag, type=typ, default=None, help=text)
    parser.add_argument("--stop-after", type=int, default=None, help="stop (and checkpoint) after this step")
    parser.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch CPU threads (default: torch's choice; 1 is faster on a machine busy with other work)",
    )
    parser.add_argument(
        "--frame-cache",
        metavar="DIR",
        default=None,
        help="decode the camera frames once into DIR (uncompressed: 5.1 GB for 200 libero_object demos) and read "
        "them memory-mapped: the same batches, and two trainings of one dataset share one copy of its frames",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--dump-grads", default=None, help=argparse.SUPPRESS)


def build_configs(args: argparse.Namespace):
    """``(ModelConfig, TrainConfig)`` from a preset plus the options given explicitly."""
    from tempovla.policy.config import ModelConfig, TrainConfig, preset

    chosen = preset(args.preset)
    fields: dict[str, dict[str, Any]] = {"model": dict(chosen.model), "train": dict(chosen.train)}
    for _, which, name, _, _ in _OPTIONS:
        value = getattr(args, name)
        if value is None:
            continue
        if name in ("image_keys", "state_keys"):
            value = tuple(k.strip() for k in value.split(",") if k.strip())
        if name == "state_keys":
            from tempovla.sim.goal_state import expand_state_keys

            value = expand_state_keys(value)  # "goal": the goal state, the same layout in every LIBERO scene
        fields[which][name] = value
    # The action width is the layout's: `--layout joint_velocity` trains an 8-dim policy without another flag.
    from tempovla.retime import ActionLayout

    fields["model"]["action_dim"] = ActionLayout.preset(fields["train"].get("layout", "libero")).dim
    return ModelConfig(**fields["model"]), TrainConfig(**fields["train"])


def run_train(args: argparse.Namespace) -> int:
    """Run ``tempovla train`` from parsed arguments; returns the exit code."""
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {args.threads}")
    # Validate the options before torch is imported, so a typo fails in a fraction of a second.
    model_cfg, train_cfg = build_configs(args)
    import torch

    from tempovla.policy.config import TrainConfig
    from tempovla.policy.train import run_config, train

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    if args.resume:
        run = Path(args.resume)
        if args.out and Path(args.out) != run:
            raise ValueError(f"--out {args.out} differs from --resume {args.resume}; a resumed run stays in place")
        saved_model, saved_train = run_config(run)
        given = {"model": model_cfg, "train": train_cfg}
        saved = {"model": saved_model, "train": saved_train}
        for flag, which, name, _, _ in _OPTIONS:
            if getattr(args, name) is None or name in _RESUMABLE:
                continue
            if getattr(given[which], name) != getattr(saved[which], name):
                raise ValueError(
                    f"{flag} {getattr(args, name)} differs from the resumed run's "
                    f"{getattr(saved[which], name)!r}; only --steps may change on --resume"
                )
        steps = args.steps if args.steps is not None else saved_train.steps
        train_cfg = TrainConfig.from_dict({**saved_train.to_dict(), "steps": steps})
        train(
            train_cfg,
            saved_model,
            run,
            resume=True,
            stop_after=args.stop_after,
            device=args.device,
            progress=not args.no_progress,
            dump_grads=args.dump_grads,
            frame_cache=args.frame_cache,
        )
        return 0
    if not args.out:
        raise ValueError("--out RUN is required (or --resume RUN)")
    train(
        train_cfg,
        model_cfg,
        args.out,
        stop_after=args.stop_after,
        device=args.device,
        progress=not args.no_progress,
        dump_grads=args.dump_grads,
        frame_cache=args.frame_cache,
    )
    return 0


def register(subparsers: Any) -> None:
    """Add ``train`` to the top-level ``tempovla`` command."""
    p = subparsers.add_parser(
        "train",
        help="train a speed-conditioned policy with online VSTA",
        description="Train a speed-conditioned flow-matching policy with online VSTA (TempoVLA Sections 3.2-3.3).",
    )
    add_train_arguments(p)
    p.set_defaults(func=run_train)


def train_main(argv: list[str] | None = None) -> int:
    """``python -m tempovla.policy.train`` / ``torchrun ... -m tempovla.policy.train``: the same options as
    ``tempovla train``; a bad input prints one line and exits 2."""
    import sys

    import torch

    parser = argparse.ArgumentParser(
        prog="python -m tempovla.policy.train",
        description="Train a speed-conditioned policy with online VSTA (the options of tempovla train).",
    )
    add_train_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_train(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()
