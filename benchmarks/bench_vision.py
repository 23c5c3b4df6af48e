"""Vision-policy training throughput: samples/s with two 128x128 cameras, beside the state-only policy in the same run.

The full training step (Dataset -> DataLoader -> compute_loss -> backward -> clip -> AdamW, online VSTA at five
speeds) of the same model shape, on synthetic reach demos that carry two cameras: state only (the baseline), then
each camera encoder of :mod:`tempovla.policy.vision` reading both cameras. Rounds alternate and the median is shown,
so the ratio to the baseline holds under the machine's load.

Usage:  python benchmarks/bench_vision.py [--steps 10] [--batch-size 64] [--rounds 3] [--threads 2] [--json]
Target (issue 37): >= 100 samples/s with two cameras on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from tempovla.policy.config import ModelConfig, TrainConfig, preset
from tempovla.policy.dataset import StepBatchSampler, VSTADataset, compute_stats, prepare_demos
from tempovla.policy.model import TempoPolicy
from tempovla.policy.synthetic import reach_episodes
from tempovla.policy.train import lr_at, param_groups
from tempovla.retime import ActionLayout

LAYOUT = ActionLayout.preset("libero")
SPEEDS = (0.5, 0.75, 1.0, 1.25, 1.5)
CAMERAS = ("agentview_rgb", "eye_in_hand_rgb")


def camera_demos(n: int, size: int):
    """Synthetic reach demos with two cameras (the wrist camera a shifted copy of the scene's)."""
    episodes = reach_episodes(n, seed=0, image_size=size)
    for ep in episodes:
        ep.obs["eye_in_hand_rgb"] = np.ascontiguousarray(np.roll(ep.obs["agentview_rgb"], 7, axis=2))
    return episodes


def train_rate(episodes, model_fields: dict, cameras: tuple[str, ...], steps: int, batch: int, warmup: int = 2):
    demos = prepare_demos(episodes, LAYOUT, image_keys=cameras)
    torch.manual_seed(0)
    side = demos[0].images[cameras[0]].shape[1] if cameras else 0
    cfg = ModelConfig(
        **model_fields,
        state_dim=demos[0].states.shape[1],
        speed_anchors=SPEEDS,
        image_keys=cameras,
        image_size=side,
    )
    model = TempoPolicy(cfg)
    model.normalizer.set_stats(compute_stats(demos))
    model.train()
    tcfg = TrainConfig(data="-", speeds=SPEEDS, steps=steps + warmup, batch_size=batch)
    opt = torch.optim.AdamW(param_groups(model, tcfg.weight_decay), lr=tcfg.lr)
    ds = VSTADataset(demos, SPEEDS, LAYOUT, cfg.horizon, seed=0)
    loader = torch.utils.data.DataLoader(ds, batch_sampler=StepBatchSampler(batch, steps + warmup))
    generator = torch.Generator().manual_seed(0)
    t0 = time.perf_counter()
    for k, b in enumerate(loader):
        if k == warmup:
            t0 = time.perf_counter()
        for g in opt.param_groups:
            g["lr"] = lr_at(k, tcfg)
        loss = model.compute_loss(b, generator=generator).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), tcfg.grad_clip)
        opt.step()
    return steps * batch / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=10, help="optimizer steps per measurement")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--rounds", type=int, default=3, help="alternating measurements; the median is shown")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("--size", type=int, default=128, help="camera side (LIBERO's 128)")
    p.add_argument("--preset", default="vision", help="model preset whose encoder settings are measured")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    episodes = camera_demos(40, args.size)
    vision = preset(args.preset).model
    shape = {k: v for k, v in vision.items() if k not in ("image_encoder", "encoder_size", "image_shift")}
    rows = {
        "state only": (shape, ()),
        "cnn, two cameras": ({**shape, "image_encoder": "cnn"}, CAMERAS),
        f"{args.preset} encoder, two cameras": (vision, CAMERAS),
    }
    rates: dict[str, list[float]] = {name: [] for name in rows}
    for _ in range(args.rounds):
        for name, (fields, cams) in rows.items():
            rates[name].append(train_rate(episodes, fields, cams, args.steps, args.batch_size))
    median = {name: statistics.median(r) for name, r in rates.items()}
    base = median["state only"]
    if args.json:
        print(json.dumps({"samples_per_s": median, "rounds": rates, "camera": args.size, "preset": vision}))
        return
    crop = f"encoder at {vision.get('encoder_size') or args.size}px, random shift {vision.get('image_shift', 0)}px"
    print(f"training samples/s, batch {args.batch_size}, {args.threads} threads, {args.size}x{args.size} cameras")
    print(f"({args.preset}: {crop}); median of {args.rounds} rounds")
    for name, rate in median.items():
        print(f"  {name:<32} {rate:8.1f}   {rate / base:5.2f}x the state-only rate")


if __name__ == "__main__":
    main()
