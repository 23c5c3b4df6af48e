"""Training with online VSTA: AdamW, linear warm-up, cosine decay to a minimum LR, gradient clipping, checkpoints that
resume bit-exactly, and DistributedDataParallel.

A run directory::

    RUN/config.json                      format, version, model and training configs (written first, atomically)
    RUN/data_facts.json                  the training data's realised Data Ratio per speed and start states
                                         (tempovla.policy.data_facts; read by tempovla eval)
    RUN/log.jsonl                        one JSON object per logged step (the loss curve)
    RUN/checkpoints/step_000400/         a directory renamed into place whole (never half-written):
        model.safetensors                weights and the normalization statistics (buffers ``normalizer.*``): the
                                         policy every consumer loads (with ``--ema-decay``, the averaged weights)
        live.safetensors                 with ``--ema-decay`` only: the optimizer's own current weights (for resume)
        optimizer.safetensors            AdamW moments and step counts, keyed by parameter name
        meta.json                        step, version, the configs it was trained with

Single process: ``tempovla train ...`` or ``python -m tempovla.policy.train ...``.
Several: ``torchrun --nproc_per_node N -m tempovla.policy.train ...`` (gloo on CPU, nccl on CUDA); the global batch is
split across ranks and the result equals the single-process run (see :class:`StepBatchSampler`).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from tempovla.common import write_json_atomic
from tempovla.policy.config import CHECKPOINT_VERSION, ModelConfig, TrainConfig

FORMAT = "tempovla.policy"
#: The optimizer's current weights in a checkpoint of a run with an EMA (``model.safetensors`` holds the average).
LIVE_WEIGHTS = "live.safetensors"


# ------------------------------------------------------------------------------------------------------------ schedule
def lr_at(step: int, cfg: TrainConfig) -> float:
    """Learning rate of optimizer step ``step`` (0-based): linear warm-up to ``lr``, cosine to ``min_lr`` at the end.

    A pure function of the step, so a resumed run needs no scheduler state.
    """
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    span = max(1, cfg.steps - cfg.warmup_steps)
    progress = min(1.0, (step - cfg.warmup_steps) / span)
    return cfg.min_lr + 0.5 * (cfg.lr - cfg.min_lr) * (1.0 + math.cos(math.pi * progress))


def ema_decay_at(done: int, decay: float) -> float:
    """The EMA decay after ``done`` optimizer steps: ``min(decay, (1 + done) / (10 + done))``, so the first, nearly
    random weights are forgotten within tens of steps instead of weighing on the average for ``1 / (1 - decay)``."""
    return min(decay, (1.0 + done) / (10.0 + done))


class WeightEMA:
    """An exponential moving average of the trainable weights, updated after every optimizer step:
    ``ema <- d * ema + (1 - d) * w`` with ``d = ema_decay_at(steps done, decay)``.

    Flow-matching policies are sampled from their averaged weights (diffusion_policy, openpi): the live weights of a
    small batch wander around the minimum, the average sits nearer it. Buffers (the normalization statistics) are
    not averaged; they are the model's own.
    """

    def __init__(self, model: torch.nn.Module, decay: float) -> None:
        self.decay = float(decay)
        self.shadow = {n: p.detach().clone() for n, p in model.named_parameters() if p.requires_grad}

    @torch.no_grad()
    def update(self, model: torch.nn.Module, done: int) -> None:
        weight = 1.0 - ema_decay_at(done, self.decay)
        params = dict(model.named_parameters())
        for name, avg in self.shadow.items():
            avg.lerp_(params[name].detach(), weight)

    def policy_state(self, model: torch.nn.Module) -> dict[str, torch.Tensor]:
        """The model's state dict with the averaged weights in place of the live ones."""
        return {k: self.shadow.get(k, v) for k, v in model.state_dict().items()}

    def load(self, state: dict[str, torch.Tensor]) -> None:
        for name, avg in self.shadow.items():
            avg.copy_(state[name])


def param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    """AdamW groups: decay matrices and convolution kernels only (not norms, biases, embeddings or soft prompts)."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        is_kernel = p.dim() >= 2 and not name.endswith(("_pos", "tokens", "camera_embed"))
        (decay if is_kernel else no_decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


# ---------------------------------------------------------------------------------------------------------- file I/O
def _write_configs(path: Path, model_cfg: ModelConfig, train_cfg: TrainConfig, **extra: Any) -> None:
    """A run's ``config.json`` or a checkpoint's ``meta.json`` (with its ``step``): format, version and both configs."""
    obj = {"format": FORMAT, "version": CHECKPOINT_VERSION, "model": model_cfg.to_dict(), "train": train_cfg.to_dict()}
    write_json_atomic(path, {**obj, **extra}, indent=2, sort_keys=True)


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: not found") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: truncated or corrupt JSON ({exc.msg} at line {exc.lineno})") from None


def _load_safetensors(path: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    if not path.is_file():
        raise ValueError(f"{path}: not found")
    try:
        return load_file(str(path))
    except Exception as exc:  # noqa: BLE001 - safetensors raises its own error types for a short or garbled file
        raise ValueError(f"{path}: truncated or corrupt checkpoint ({exc})") from None


def run_config(run: str | os.PathLike) -> tuple[ModelConfig, TrainConfig]:
    """The configs a run directory was created with."""
    run = Path(run)
    cfg = _read_json(run / "config.json")
    if cfg.get("format") != FORMAT:
        raise ValueError(f"{run / 'config.json'}: not a tempovla policy run (format {cfg.get('format')!r})")
    if cfg.get("version") != CHECKPOINT_VERSION:
        raise ValueError(
            f"{run / 'config.json'}: checkpoint version {cfg.get('version')!r}, this tempovla reads "
            f"version {CHECKPOINT_VERSION}"
        )
    return ModelConfig.from_dict(cfg["model"]), TrainConfig.from_dict(cfg["train"])


def checkpoints(run: Path) -> list[Path]:
    """Complete checkpoints of a run, oldest first (hidden temporary directories are ignored)."""
    root = run / "checkpoints"
    return sorted(p for p in root.glob("step_*") if p.is_dir()) if root.is_dir() else []


def save_checkpoint(
    run: Path,
    step: int,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    ema: WeightEMA | None = None,
) -> Path:
    """Write ``RUN/checkpoints/step_<step>`` atomically (a temporary directory, then one rename); with ``ema``,
    ``model.safetensors`` holds the averaged weights and ``live.safetensors`` the optimizer's."""
    from safetensors.torch import save_file

    root = run / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"step_{step:06d}"
    tmp = root / f".tmp_step_{step:06d}_{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    metadata = {"format": FORMAT, "version": str(CHECKPOINT_VERSION)}
    live = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    if ema is None:
        save_file(live, str(tmp / "model.safetensors"), metadata=metadata)
    else:
        policy = {k: v.detach().cpu().contiguous() for k, v in ema.policy_state(model).items()}
        save_file(policy, str(tmp / "model.safetensors"), metadata=metadata)
        save_file(live, str(tmp / LIVE_WEIGHTS), metadata=metadata)
    save_file(_optimizer_tensors(model, optimizer), str(tmp / "optimizer.safetensors"))
    _write_configs(tmp / "meta.json", model_cfg, train_cfg, step=step)
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    return final


def _optimizer_tensors(model: torch.nn.Module, optimizer: torch.optim.Optimizer) -> dict[str, torch.Tensor]:
    names = {id(p): n for n, p in model.named_parameters()}
    out = {}
    for p, st in optimizer.state.items():
        for key, value in st.items():
            out[f"{names[id(p)]}::{key}"] = torch.as_tensor(value).detach().cpu().clone()
    return out


def _load_optimizer(path: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer) -> None:
    tensors = _load_safetensors(path)
    params = dict(model.named_parameters())
    for key, value in tensors.items():
        name, _, field = key.partition("::")
        if name not in params:
            raise ValueError(f"{path}: optimizer state of unknown parameter {name!r} (another config?)")
        p = params[name]
        if field in ("exp_avg", "exp_avg_sq") and value.shape != p.shape:
            raise ValueError(
                f"{path}: optimizer state {key!r} has shape {tuple(value.shape)}, parameter has {tuple(p.shape)}"
            )
        optimizer.state[p][field] = value.to(p.device) if field != "step" else value
    missing = [n for n, p in params.items() if p.requires_grad and p not in optimizer.state]
    if tensors and missing:
        raise ValueError(f"{path}: no optimizer state for parameter {missing[0]!r}")


def load_model_state(model: torch.nn.Module, path: Path) -> None:
    """Load ``model.safetensors`` strictly: a missing, unexpected or mis-shaped key is a one-line error naming it."""
    state = _load_safetensors(path)
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    if missing:
        raise ValueError(f"{path}: missing key {missing[0]!r} (a checkpoint of another config?)")
    unexpected = [k for k in state if k not in own]
    if unexpected:
        raise ValueError(f"{path}: unexpected key {unexpected[0]!r} (a checkpoint of another config?)")
    for k, v in state.items():
        if v.shape != own[k].shape:
            raise ValueError(f"{path}: {k!r} has shape {tuple(v.shape)}, this config expects {tuple(own[k].shape)}")
    model.load_state_dict(state, strict=True)
    if not bool(model.normalizer.initialized):
        raise ValueError(f"{path}: the normalization statistics were never set")


def load_policy(run: str | os.PathLike, *, step: int | None = None, device: str = "cpu"):
    """The trained :class:`~tempovla.policy.model.TempoPolicy` of a run (the latest checkpoint unless ``step``)."""
    from tempovla.policy.model import TempoPolicy

    run = Path(run)
    model_cfg, _ = run_config(run)
    ckpts = checkpoints(run)
    if step is not None:
        ckpts = [c for c in ckpts if c.name == f"step_{step:06d}"]
    if not ckpts:
        raise ValueError(f"{run}: no checkpoint{'' if step is None else f' at step {step}'}")
    model = TempoPolicy(model_cfg).to(device)
    load_model_state(model, ckpts[-1] / "model.safetensors")
    return model.eval()


# -------------------------------------------------------------------------------------------------------- training
def _dist_info() -> tuple[int, int, int]:
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0))


def read_training_episodes(train_cfg: TrainConfig, frame_cache: str | os.PathLike | None = None) -> list:
    """The demonstrations of ``train_cfg.data``, observations included (camera frames memory-mapped from
    ``frame_cache`` when given: :mod:`tempovla.data.frame_cache`)."""
    from tempovla.data.episodes import read_episodes

    if not train_cfg.data:
        raise ValueError("no training data given (--data DIR)")
    from tempovla.sim.goal_episodes import with_goal_progress, with_goal_slots
    from tempovla.sim.goal_state import GOAL_PROGRESS_KEY, GOAL_STATE_KEYS, ROBOT_KEYS

    episodes = read_episodes(train_cfg.data, frame_cache=frame_cache)
    if set(train_cfg.state_keys) & (set(GOAL_STATE_KEYS) - set(ROBOT_KEYS)):
        # files generated before the simulator emitted the goal state get it from their stored object poses
        episodes = with_goal_slots(episodes)
    if GOAL_PROGRESS_KEY in train_cfg.state_keys:
        # the sub-task indicator, from the stored simulator states (files made before the simulator emitted it)
        episodes = with_goal_progress(episodes)
    return episodes


def prepare_data(train_cfg: TrainConfig, model_cfg: ModelConfig, episodes: list | None = None):
    """Read (unless ``episodes`` are given), validate and split the demonstrations: ``(train demos, held-out demos,
    layout)``."""
    from tempovla.policy.dataset import prepare_demos, split_holdout
    from tempovla.retime import ActionLayout

    if not train_cfg.data:
        raise ValueError("no training data given (--data DIR)")
    layout = ActionLayout.preset(train_cfg.layout)
    if layout.dim != model_cfg.action_dim:
        raise ValueError(
            f"layout {layout.name!r} has {layout.dim} action columns, model action_dim is {model_cfg.action_dim}"
        )
    episodes = read_training_episodes(train_cfg) if episodes is None else episodes
    demos = prepare_demos(
        episodes,
        layout,
        state_key=train_cfg.state_key,
        state_keys=train_cfg.state_keys,
        image_keys=model_cfg.image_keys,
        default_instruction=train_cfg.instruction,
        action_origin=model_cfg.action_origin,
    )
    train_demos, held = split_holdout(demos, train_cfg.holdout)
    return train_demos, held, layout


def train(
    train_cfg: TrainConfig,
    model_cfg: ModelConfig,
    out: str | os.PathLike,
    *,
    resume: bool = False,
    stop_after: int | None = None,
    device: str = "cpu",
    progress: bool = True,
    dump_grads: str | None = None,
    frame_cache: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Train (or continue) a run.

    Args:
        train_cfg: the recipe; ignored on ``resume`` except ``steps`` (the saved one is used).
        model_cfg: the model; ``state_dim`` is filled in from the data.
        out: the run directory.
        resume: continue from the latest checkpoint in ``out``, bit-exactly.
        stop_after: stop (and checkpoint) after this global step, for a run split in parts; the LR schedule still
            spans ``train_cfg.steps``.
        device: ``"cpu"`` or ``"cuda"``.
        progress: show a tqdm bar (rank 0).
        dump_grads: write the (synchronised) gradients of the first step of this call to this safetensors file,
            before clipping (used by the DDP test).
        frame_cache: a directory to decode the camera frames into once and read them from memory-mapped (the same
            batches; two trainings of one dataset then share one copy of its frames).

    Returns:
        ``{"step", "loss", "samples_per_s", "run"}`` of the final step.
    """
    run = Path(out)
    rank, world, local_rank = _dist_info()
    device = _init_distributed(device, world, local_rank)
    start_step, ckpt = 0, None
    if resume:
        start_step, ckpt, model_cfg, train_cfg = _resume_point(run, train_cfg)
    episodes = read_training_episodes(train_cfg, frame_cache)
    train_demos, _, layout = prepare_data(train_cfg, model_cfg, episodes)
    model_cfg = _with_data_dims(model_cfg, train_cfg, train_demos)
    if rank == 0 and not resume:
        _create_run(run, model_cfg, train_cfg, episodes, train_demos)
    model, optimizer = _build_model(model_cfg, train_cfg, train_demos, device)
    ema = WeightEMA(model, train_cfg.ema_decay) if train_cfg.ema_decay > 0 else None
    if ckpt is not None:
        _load_training_state(ckpt, model, optimizer, ema)
        if rank == 0:
            _truncate_log(run / "log.jsonl", start_step)
    end = train_cfg.steps if stop_after is None else min(train_cfg.steps, stop_after)
    loader = _loader(train_demos, layout, model_cfg, train_cfg, start_step, end, rank, world)
    loop = _Loop(run, model, optimizer, model_cfg, train_cfg, device, rank, world, dump_grads, ema)
    last = loop.run(loader, start_step, end, progress=progress and rank == 0)
    if world > 1:
        torch.distributed.barrier()
    if rank == 0 and progress:
        print(
            f"trained {run}: step {last['step']}/{train_cfg.steps}, loss {last['loss']:.4f}, "
            f"{last['samples_per_s']:.0f} samples/s",
            file=sys.stderr,
        )
    return last


def _load_training_state(
    ckpt: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer, ema: WeightEMA | None
) -> None:
    """Weights, optimizer moments and the EMA of a checkpoint, as training left them."""
    if ema is None:
        load_model_state(model, ckpt / "model.safetensors")
    else:
        if not (ckpt / LIVE_WEIGHTS).is_file():
            raise ValueError(f"{ckpt}: no {LIVE_WEIGHTS} (a checkpoint written without --ema-decay?)")
        load_model_state(model, ckpt / "model.safetensors")
        ema.load(dict(model.state_dict()))
        load_model_state(model, ckpt / LIVE_WEIGHTS)
    _load_optimizer(ckpt / "optimizer.safetensors", model, optimizer)


def _init_distributed(device: str, world: int, local_rank: int) -> str:
    """Join the process group of a multi-process run; the device this process trains on."""
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    if device.startswith("cuda"):
        device = f"cuda:{local_rank}" if world > 1 else device
        torch.cuda.set_device(device)
    return device


def _resume_point(run: Path, train_cfg: TrainConfig) -> tuple[int, Path, ModelConfig, TrainConfig]:
    """``(step, checkpoint, model config, train config)`` to continue a run from: its latest checkpoint and its saved
    configs, with only ``steps`` taken from ``train_cfg`` (a run may be extended)."""
    saved_model, saved_train = run_config(run)
    ckpts = checkpoints(run)
    if not ckpts:
        raise ValueError(f"{run}: nothing to resume (no checkpoint)")
    meta = _read_json(ckpts[-1] / "meta.json")
    if saved_train.steps != train_cfg.steps:
        saved_train = TrainConfig.from_dict({**saved_train.to_dict(), "steps": train_cfg.steps})
    return int(meta["step"]), ckpts[-1], saved_model, saved_train


def _image_side(demos: Sequence[Any]) -> int:
    """The one square size of every demo's camera images (0 without images); other shapes are a one-line error."""
    shapes = {(key, img.shape[1:3]) for d in demos for key, img in d.images.items()}
    if not shapes:
        return 0
    (height, width), *others = {hw for _, hw in shapes}
    if others or height != width:
        seen = ", ".join(f"{key} {h}x{w}" for key, (h, w) in sorted(shapes))
        raise ValueError(f"camera images must all be square and of one size (the simulator renders one), got {seen}")
    return int(height)


def _with_data_dims(model_cfg: ModelConfig, train_cfg: TrainConfig, demos: Sequence[Any]) -> ModelConfig:
    """The model config with what the data decides: the state width and the keys it is composed of, the data's
    observation naming (which eval builds its simulator in), the side of its camera images (which eval renders at)
    and the training speeds as its anchors."""
    state_dim = demos[0].states.shape[1]
    if model_cfg.state_dim not in (0, state_dim):
        raise ValueError(f"model state_dim is {model_cfg.state_dim}, data {train_cfg.data!r} has {state_dim}")
    data = {"state_keys": demos[0].state_keys, "obs_names": demos[0].obs_names, "image_size": _image_side(demos)}
    return ModelConfig.from_dict(
        {**model_cfg.to_dict(), "state_dim": state_dim, "speed_anchors": train_cfg.speeds, **data}
    )


def _create_run(
    run: Path, model_cfg: ModelConfig, train_cfg: TrainConfig, episodes: Sequence[Any], demos: Sequence[Any]
) -> None:
    """A new run directory: ``config.json``, the facts of its training data, an empty log."""
    from tempovla.policy.data_facts import write_data_facts

    run.mkdir(parents=True, exist_ok=True)
    if (run / "config.json").exists():
        raise ValueError(f"{run}: already holds a run; pass --resume {run} to continue it or pick another --out")
    _write_configs(run / "config.json", model_cfg, train_cfg)
    write_data_facts(run, episodes, [d.actions for d in demos], train_cfg)
    (run / "log.jsonl").write_text("")


def _build_model(model_cfg: ModelConfig, train_cfg: TrainConfig, demos: Sequence[Any], device: str):
    """The policy, seeded and with the data's normalization statistics, and its AdamW."""
    from tempovla.policy.dataset import compute_stats, history_stats
    from tempovla.policy.model import TempoPolicy

    torch.manual_seed(train_cfg.seed)
    model = TempoPolicy(model_cfg).to(device)
    # with an action origin, a chunk's offsets reach about horizon x the fastest speed frames ahead
    span = math.ceil(model_cfg.horizon * max(train_cfg.speeds))
    model.normalizer.set_stats(history_stats(compute_stats(demos, origin_span=span), model_cfg.history_lag))
    optimizer = torch.optim.AdamW(
        param_groups(model, train_cfg.weight_decay), lr=train_cfg.lr, betas=(0.9, 0.95), eps=1e-8
    )
    return model, optimizer


def _loader(
    demos: Sequence[Any],
    layout: Any,
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    start_step: int,
    end: int,
    rank: int,
    world: int,
) -> torch.utils.data.DataLoader:
    """Online-VSTA batches of steps ``start_step .. end - 1``, this rank's slice of each."""
    from tempovla.policy.dataset import StepBatchSampler, VSTADataset

    dataset = VSTADataset(
        demos,
        train_cfg.speeds,
        layout,
        model_cfg.horizon,
        seed=train_cfg.seed,
        retime_mode=train_cfg.retime_mode,
        time_sampling=model_cfg.time_sampling,
        history_lag=model_cfg.history_lag,
    )
    sampler = StepBatchSampler(train_cfg.batch_size, end, start_step=start_step, rank=rank, world_size=world)
    return torch.utils.data.DataLoader(
        dataset, batch_sampler=sampler, num_workers=train_cfg.num_workers, persistent_workers=False
    )


class _Loop:
    """The optimization loop of one :func:`train` call: steps, the loss log, checkpoints."""

    def __init__(
        self,
        run: Path,
        model: torch.nn.Module,
        optimizer: torch.optim.Optimizer,
        model_cfg: ModelConfig,
        train_cfg: TrainConfig,
        device: str,
        rank: int,
        world: int,
        dump_grads: str | None,
        ema: WeightEMA | None = None,
    ) -> None:
        self.run_dir, self.model, self.optimizer, self.ema = run, model, optimizer, ema
        self.model_cfg, self.cfg, self.device = model_cfg, train_cfg, device
        self.rank, self.world, self.dump_grads = rank, world, dump_grads
        self.net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model

    def run(self, loader: Any, start_step: int, end: int, *, progress: bool) -> dict[str, Any]:
        from tqdm import tqdm

        bar = tqdm(total=end, initial=start_step, disable=not progress, desc="train", unit="step", dynamic_ncols=True)
        log_file = (self.run_dir / "log.jsonl").open("a") if self.rank == 0 else None
        self.t0 = self.window_t = time.perf_counter()
        self.window_n = 0
        last = {"step": start_step, "loss": float("nan"), "samples_per_s": 0.0, "run": str(self.run_dir)}
        try:
            for step, batch in enumerate(loader, start=start_step):
                loss, grad_norm, lr = self.step(step, batch, first=step == start_step)
                done = step + 1
                if done % self.cfg.log_every == 0 or done == end:
                    last = self.log(done, loss, grad_norm, lr, log_file)
                    bar.set_postfix(loss=f"{last['loss']:.4f}", samples_s=f"{last['samples_per_s']:.0f}")
                bar.update(1)
                if self.rank == 0 and self.cfg.save_every and done % self.cfg.save_every == 0 and done != end:
                    save_checkpoint(self.run_dir, done, self.model, self.optimizer, self.model_cfg, self.cfg, self.ema)
            if self.rank == 0 and end > start_step:
                save_checkpoint(self.run_dir, end, self.model, self.optimizer, self.model_cfg, self.cfg, self.ema)
        finally:
            bar.close()
            if log_file is not None:
                log_file.close()
        return last

    def step(self, step: int, batch: dict[str, Any], *, first: bool) -> tuple[torch.Tensor, torch.Tensor, float]:
        """One optimizer step at the schedule's learning rate: ``(loss, gradient norm before clipping, lr)``."""
        lr = lr_at(step, self.cfg)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        batch = {k: v.to(self.device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        loss = self.net(batch).mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.dump_grads is not None and first and self.rank == 0:
            from safetensors.torch import save_file

            grads = {
                n: p.grad.detach().cpu().contiguous() for n, p in self.model.named_parameters() if p.grad is not None
            }
            save_file(grads, self.dump_grads)
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.grad_clip)
        self.optimizer.step()
        if self.ema is not None:
            self.ema.update(self.model, step + 1)
        self.window_n += self.cfg.batch_size
        return loss, grad_norm, lr

    def log(self, done: int, loss: torch.Tensor, grad_norm: torch.Tensor, lr: float, log_file: Any) -> dict[str, Any]:
        """The loss averaged over ranks and the samples/s since the last log line; written to ``log.jsonl``."""
        loss_value = loss.detach()
        if self.world > 1:
            torch.distributed.all_reduce(loss_value)
            loss_value /= self.world
        now = time.perf_counter()
        sps = self.window_n / max(now - self.window_t, 1e-9)
        self.window_t, self.window_n = now, 0
        last = {
            "step": done,
            "loss": float(loss_value),
            "lr": lr,
            "grad_norm": float(grad_norm),
            "samples_per_s": sps,
            "time_s": now - self.t0,
            "run": str(self.run_dir),
        }
        if log_file is not None:
            log_file.write(json.dumps({k: v for k, v in last.items() if k != "run"}) + "\n")
            log_file.flush()
        return last


def _truncate_log(path: Path, step: int) -> None:
    """Drop log lines written after ``step`` (a run killed between its last checkpoint and its next log line), and a
    last line cut short by the kill."""
    if not path.exists():
        return
    kept = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["step"] <= step:
                kept.append(line)
        except (json.JSONDecodeError, KeyError, TypeError):
            continue
    path.write_text("".join(line + "\n" for line in kept))


if __name__ == "__main__":  # run as a script this module is __main__: importing the CLI makes no circle
    from tempovla.policy.cli import train_main

    raise SystemExit(train_main())
