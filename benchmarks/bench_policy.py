"""Policy throughput: training samples/s at batch 64 (2 threads) and inference ms per chunk (1 thread).

Each figure is printed beside a baseline measured in the same process and run, so the ratio holds under the machine's
load even where the absolute figure moves:

  training   online VSTA at 5 speeds (a fresh re-timing per sample, the real data path: Dataset -> DataLoader ->
             compute_loss -> backward -> clip -> AdamW), beside the same loop at speed 1 only (plain behaviour cloning
             data, no re-timing): the difference is the cost of online VSTA.
  inference  sample_actions (prefix encoded once and its keys/values cached, the adaRMSNorm modulations of all 10 Euler
             steps in one call, 10 steps of the action expert), beside a naive sampler that re-encodes the prefix and
             the modulations at every Euler step.

Usage:  python benchmarks/bench_policy.py [--preset small|tiny] [--data DIR] [--conditioning text] [--steps 20] [--json]
(``--preset tiny`` is the model ``tempovla demo`` trains.)
Targets (issue #4): >= 200 training samples/s at batch 64 on 2 cores; <= 20 ms per chunk on one core.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np
import torch

from tempovla.policy import flow
from tempovla.policy.config import ModelConfig, TrainConfig, preset
from tempovla.policy.dataset import StepBatchSampler, VSTADataset, compute_stats, prepare_demos
from tempovla.policy.model import TempoPolicy
from tempovla.policy.synthetic import reach_episodes
from tempovla.policy.train import lr_at, param_groups
from tempovla.retime import ActionLayout

LAYOUT = ActionLayout.preset("libero")
SPEEDS = (0.5, 0.75, 1.0, 1.25, 1.5)


def load_demos(data: str | None):
    if data:
        from tempovla.data.episodes import read_episodes

        return prepare_demos(read_episodes(data), LAYOUT)
    return prepare_demos(reach_episodes(40, seed=0), LAYOUT)


def build(demos, conditioning: str, preset_name: str = "small") -> TempoPolicy:
    torch.manual_seed(0)
    shape = preset(preset_name).model
    cfg = ModelConfig(**shape, state_dim=demos[0].states.shape[1], conditioning=conditioning, speed_anchors=SPEEDS)
    model = TempoPolicy(cfg)
    model.normalizer.set_stats(compute_stats(demos))
    return model


def train_rate(
    demos, conditioning: str, speeds, steps: int, batch: int, preset_name: str = "small", warmup: int = 3
) -> float:
    """Samples/s of the full training step, data loading included."""
    model = build(demos, conditioning, preset_name)
    cfg = TrainConfig(data="-", speeds=speeds, steps=steps + warmup, batch_size=batch)
    opt = torch.optim.AdamW(param_groups(model, cfg.weight_decay), lr=cfg.lr)
    ds = VSTADataset(demos, speeds, LAYOUT, model.config.horizon, seed=0)
    loader = torch.utils.data.DataLoader(ds, batch_sampler=StepBatchSampler(batch, steps + warmup))
    t0 = None
    for k, b in enumerate(loader):
        if k == warmup:
            t0 = time.perf_counter()
        for g in opt.param_groups:
            g["lr"] = lr_at(k, cfg)
        loss = model.compute_loss(b).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
    return steps * batch / (time.perf_counter() - t0)


@torch.inference_mode()
def naive_sample(model: TempoPolicy, obs, speed: float, noise: torch.Tensor, num_steps: int = 10) -> torch.Tensor:
    """The baseline: the same network, re-encoding the prefix and the modulations at every Euler step."""
    state = model.normalizer.state(torch.as_tensor(obs["state"])[None])
    s = torch.tensor([speed])

    def velocity(x, t):
        prefix, mask = model.embed_prefix(state, [obs["instruction"]], s)
        kv, attn = model._expert_inputs(prefix, mask)
        return model.velocity(x, model.modulations(t, s), kv, attn)

    return model.normalizer.unaction(flow.euler_integrate(velocity, noise, num_steps))


def infer_ms(model: TempoPolicy, obs, fn, repeats: int) -> float:
    noise = torch.randn(1, model.config.horizon, model.config.action_dim)
    for _ in range(3):
        fn(model, obs, 1.0, noise)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn(model, obs, 1.0, noise)
        times.append((time.perf_counter() - t) * 1000)
    return statistics.median(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", help="HDF5 file or directory (default: 40 synthetic reach demos)")
    p.add_argument("--conditioning", default="text")
    p.add_argument("--preset", default="small", help="model shape: small (default) or tiny (the demo's)")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--rounds", type=int, default=3, help="alternating training measurements; the median is shown")
    p.add_argument("--train-threads", type=int, default=2, help="torch threads of the training measurement")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()

    demos = load_demos(args.data)
    torch.set_num_threads(args.train_threads)
    load_before = os.getloadavg()[0]
    # Alternate the two loops and keep the median of each: other work on a shared machine comes in bursts.
    vstas, plains = [], []
    for _ in range(args.rounds):
        vstas.append(train_rate(demos, args.conditioning, SPEEDS, args.steps, args.batch_size, args.preset))
        plains.append(train_rate(demos, args.conditioning, (1.0,), args.steps, args.batch_size, args.preset))
    vsta, plain = statistics.median(vstas), statistics.median(plains)

    torch.set_num_threads(1)
    model = build(demos, args.conditioning, args.preset).eval()
    obs = {"state": demos[0].states[0], "instruction": demos[0].instruction}
    # Warm the prompt cache: a deployed policy sees the same few prompts over and over.
    model.sample_actions(obs, speed=1.0)
    cached = infer_ms(model, obs, lambda m, o, s, n: m.sample_actions(o, speed=s, noise=n), args.repeats)
    naive = infer_ms(model, obs, naive_sample, args.repeats)

    result = {
        "preset": args.preset,
        "conditioning": args.conditioning,
        "params": sum(p.numel() for p in model.parameters()),
        "batch_size": args.batch_size,
        "train_threads": args.train_threads,
        "train_samples_per_s": {"online_vsta_5_speeds": vsta, "baseline_speed_1_no_retiming": plain},
        "infer_ms_per_chunk_1_thread": {"kv_cached_prefix": cached, "baseline_prefix_every_step": naive},
        "train_rounds": {"online_vsta_5_speeds": vstas, "baseline_speed_1_no_retiming": plains},
        "load_average_1min": [load_before, os.getloadavg()[0]],
        "cpus": os.cpu_count(),
    }
    if args.json:
        print(json.dumps(result))
        return
    print(
        f"preset={args.preset}  conditioning={args.conditioning}  params={result['params']:,}  "
        f"data={args.data or 'synthetic'}  cpus={os.cpu_count()}  "
        f"load average {load_before:.1f} -> {os.getloadavg()[0]:.1f}"
    )
    print(
        f"training, batch {args.batch_size}, {args.train_threads} threads: online VSTA {vsta:7.0f} samples/s   "
        f"baseline (speed 1, no re-timing) {plain:7.0f} samples/s   target >= 200"
    )
    print(f"  rounds: VSTA {[round(v) for v in vstas]}  baseline {[round(v) for v in plains]}")
    print(
        f"inference, 1 thread, 10 Euler steps: {cached:6.2f} ms/chunk   "
        f"baseline (prefix re-encoded every step) {naive:6.2f} ms/chunk   target <= 20"
    )


if __name__ == "__main__":
    np.seterr(all="raise")
    main()
