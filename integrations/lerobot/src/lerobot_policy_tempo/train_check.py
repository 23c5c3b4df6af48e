"""End-to-end CPU check: demonstrations -> LeRobot v3 export -> ``lerobot-train`` with a tempo policy -> checkpoint.

``smolvla_tempo`` runs through the real ``lerobot-train`` console script; ``pi05_tempo`` runs through the same
``lerobot.scripts.lerobot_train.main()`` in a child interpreter that first applies :func:`tiny.tiny_pi05` (pi0.5's
sizes cannot be made tiny from the command line). Both use tiny random backbones built locally (no hub), train a few
steps on online-VSTA batches, save a checkpoint, and the checkpoint is reloaded (policy + preprocessor) to predict one
chunk at two speeds. Used by the plugin's tests on synthetic data, and by hand on generated LIBERO data::

    python -m lerobot_policy_tempo.train_check --data /tmp/lo6img --work /tmp/check6 --steps 3

(``--data``: a tempovla HDF5 file / folder, exported first, or a LeRobot v3 dataset directory; SmolVLA and pi0.5 need
at least one camera, so generate with ``tempovla generate --images``.)
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

POLICIES = ("smolvla_tempo", "pi05_tempo")
_STEP = re.compile(r"step:(\d+) .*? loss:([0-9.]+)")

# The plugin is imported here before lerobot_train, so its import-time hook finds nothing to wrap: install it
# explicitly once lerobot_train is loaded (what a script that imports the plugin first must do too).
_PI05_CHILD = """
import sys
from lerobot.scripts.lerobot_train import main
from lerobot_policy_tempo import install_train_hook
from lerobot_policy_tempo.tiny import tiny_pi05
assert install_train_hook()
with tiny_pi05(sys.argv[1]):
    sys.argv = ["lerobot-train", *sys.argv[2:]]
    main()
"""


def _cli_value(value: Any) -> str:
    if isinstance(value, tuple | list):
        return "[" + ",".join(str(v) for v in value) + "]"
    return str(value).lower() if isinstance(value, bool) else str(value)


def policy_fields(policy: str, work: Path) -> dict[str, Any]:
    """The tiny-model ``--policy.*`` fields of ``policy``, building its local backbone / tokenizer under ``work``."""
    from lerobot_policy_tempo.tiny import build_tiny_smolvlm, tiny_pi05, tiny_smolvla_kwargs

    if policy == "smolvla_tempo":
        backbone = work / "tiny_smolvlm"
        if not (backbone / "config.json").is_file():
            build_tiny_smolvlm(backbone)
        return tiny_smolvla_kwargs(backbone)
    if policy == "pi05_tempo":
        with tiny_pi05(work / "tiny_paligemma_tokenizer") as fields:
            return dict(fields)
    raise ValueError(f"unknown policy {policy!r}; expected one of {', '.join(POLICIES)}")


def train_argv(policy: str, fields: dict[str, Any], root: Path, repo_id: str, out: Path, steps: int, batch: int):
    """``lerobot-train`` arguments: the dataset, the tiny policy, a few CPU steps, one checkpoint at the end."""
    argv = [f"--policy.type={policy}"]
    argv += [f"--policy.{k}={_cli_value(v)}" for k, v in fields.items()]
    argv += [
        f"--dataset.repo_id={repo_id}",
        f"--dataset.root={root}",
        f"--output_dir={out}",
        f"--steps={steps}",
        f"--batch_size={batch}",
        "--num_workers=0",
        "--log_freq=1",
        f"--save_freq={steps}",
        "--wandb.enable=false",
        "--seed=0",
    ]
    return argv


def run(
    policy: str,
    root: Path,
    repo_id: str,
    work: Path,
    *,
    steps: int = 3,
    batch: int = 4,
    conditioning: str = "text",
    timeout: int = 900,
) -> dict[str, Any]:
    """Train ``policy`` (with ``conditioning``) on the LeRobot dataset at ``root`` through lerobot-train; returns a
    summary dict.

    Raises:
        RuntimeError: lerobot-train failed (its last output lines are in the message), logged no loss per step, or
        did not apply online VSTA.
    """
    work.mkdir(parents=True, exist_ok=True)
    fields = {**policy_fields(policy, work), "conditioning": conditioning}
    out = work / f"run_{policy}_{conditioning}"
    argv = train_argv(policy, fields, root, repo_id, out, steps, batch)
    if policy == "smolvla_tempo":
        cmd = [str(Path(sys.executable).parent / "lerobot-train"), *argv]
    else:
        cmd = [sys.executable, "-c", _PI05_CHILD, str(work / "tiny_paligemma_tokenizer"), *argv]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    start = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    seconds = time.perf_counter() - start
    log = res.stdout + res.stderr
    if res.returncode != 0:
        raise RuntimeError(f"lerobot-train {policy} exited {res.returncode}:\n" + "\n".join(log.splitlines()[-30:]))
    losses = {int(m.group(1)): float(m.group(2)) for m in _STEP.finditer(log)}
    if sorted(losses) != list(range(1, steps + 1)):
        raise RuntimeError(f"lerobot-train {policy}: expected a loss for steps 1..{steps}, got {sorted(losses)}")
    if "tempovla: online VSTA" not in log:
        raise RuntimeError(f"lerobot-train {policy}: the VSTA dataset hook did not run")
    checkpoint = out / "checkpoints" / f"{steps:06d}" / "pretrained_model"
    chunk = reload_and_predict(policy, checkpoint, root, repo_id, work)
    return {
        "policy": policy,
        "steps": steps,
        "batch_size": batch,
        "losses": [losses[k] for k in sorted(losses)],
        "seconds": round(seconds, 1),
        "checkpoint": str(checkpoint),
        **chunk,
    }


def reload_and_predict(policy: str, checkpoint: Path, root: Path, repo_id: str, work: Path) -> dict[str, Any]:
    """Reload a lerobot-train checkpoint (policy + saved preprocessor) and predict one chunk at 0.5x and 1.5x."""
    import contextlib

    import torch
    from lerobot.datasets import LeRobotDataset
    from lerobot.processor import PolicyProcessorPipeline

    from lerobot_policy_tempo.modeling_pi05_tempo import PI05TempoPolicy
    from lerobot_policy_tempo.modeling_smolvla_tempo import SmolVLATempoPolicy
    from lerobot_policy_tempo.tiny import tiny_pi05

    cls = SmolVLATempoPolicy if policy == "smolvla_tempo" else PI05TempoPolicy
    scope = tiny_pi05(work / "tiny_paligemma_tokenizer") if policy == "pi05_tempo" else contextlib.nullcontext()
    with scope:
        model = cls.from_pretrained(checkpoint)
    pre = PolicyProcessorPipeline.from_pretrained(checkpoint, config_filename="policy_preprocessor.json")
    item = LeRobotDataset(repo_id, root=root)[0]
    frame = {k: v for k, v in item.items() if k.startswith("observation.") or k == "task"}
    chunks = {}
    for speed in (0.5, 1.5):
        batch = pre({**frame, "observation.speed": torch.tensor([speed])})
        torch.manual_seed(0)
        chunks[speed] = model.predict_action_chunk(batch)
    return {
        "conditioning": model.config.conditioning,
        "chunk_shape": list(chunks[0.5].shape),
        "prompt": batch["task"][0] if "task" in batch else None,
        "speed_changes_chunk": not torch.allclose(chunks[0.5], chunks[1.5]),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True, help="tempovla HDF5 file / folder, or a LeRobot v3 dataset dir")
    parser.add_argument("--work", required=True, help="scratch folder (export, backbones, runs)")
    parser.add_argument("--policies", default=",".join(POLICIES), help="comma-separated (default %(default)s)")
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--conditioning", default="text", help="text (default), modulation or soft_prompt")
    args = parser.parse_args(argv)
    from tempovla.data import read_episodes
    from tempovla.data.lerobot import export_lerobot, is_lerobot_dataset

    work = Path(args.work)
    data = Path(args.data)
    repo_id = "tempovla/train_check"
    if is_lerobot_dataset(data):
        root = data
    else:
        root = work / "lerobot_dataset"
        if not root.exists():
            export_lerobot(read_episodes(data), root, repo_id, source=str(data))
    for policy in args.policies.split(","):
        summary = run(
            policy.strip(), root, repo_id, work, steps=args.steps, batch=args.batch_size, conditioning=args.conditioning
        )
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
