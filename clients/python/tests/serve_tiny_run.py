"""Run by the *server's* interpreter (a tempovla install), never imported by the client tests: train a tiny policy
for 3 steps into ``argv[1]`` (seconds on a CPU; the plumbing matters here, not skill) and serve it with
``tempovla serve --port 0``; the listening line goes to stdout."""

import sys
from pathlib import Path

from tempovla.data.episodes import write_episodes
from tempovla.policy.config import ModelConfig, TrainConfig
from tempovla.policy.synthetic import reach_episodes
from tempovla.policy.train import train
from tempovla.serve.cli import main

root = Path(sys.argv[1])
if not (root / "run" / "config.json").is_file():
    write_episodes(root / "reach.hdf5", reach_episodes(4, seed=2), compression=None)
    model = ModelConfig(
        conditioning="text",
        d_model=32,
        num_heads=4,
        prefix_layers=1,
        expert_layers=1,
        mod_hidden=16,
        max_text_tokens=16,
    )
    data = TrainConfig(
        data=str(root / "reach.hdf5"), speeds=(0.5, 1.0, 1.5), steps=3, batch_size=8, warmup_steps=1, log_every=1
    )
    train(data, model, root / "run", progress=False)
sys.exit(main(["--run", str(root / "run"), "--port", "0", "--quiet", *sys.argv[2:]]))
