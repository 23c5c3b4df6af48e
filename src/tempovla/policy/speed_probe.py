"""The open-loop speed probe: does the speed input work? Predicted per-step translation magnitude at speed s, over
that at 1x (the *magnitude ratio*; not the paper's Model Ratio, which is a closed-loop step ratio measured by
``tempovla eval``, nor its Data Ratio, a frame ratio of the re-timed data: see :mod:`tempovla.eval.metrics`).

On held-out observations, the policy predicts a chunk at each commanded speed from the *same* observation and the
*same* starting noise, so the only thing that changes is s. The statistic is the mean Euclidean norm of the translation
part of the predicted actions (all H steps). Ideally ``magnitude_ratio(s) = s``; the re-timed data itself gives a
slightly different figure near phase ends (a chunk at 1.5x spans 15 source steps, reaching further into a slower
stretch), so the same statistic on the re-timed held-out demonstrations is reported beside it as
``data_magnitude_ratio``.

``python -m tempovla.policy.speed_probe RUN [--data DIR] [--speeds 0.5,...] [--num-obs 256] [--json]``
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tempovla.common import format_speed, parse_speeds
from tempovla.policy.dataset import Demo
from tempovla.policy.transforms import stack_inputs
from tempovla.retime import ActionLayout, retime


def _translation_cols(layout: ActionLayout) -> list[int]:
    parts = layout.parts_of("translation")
    if not parts:
        raise ValueError(f"layout {layout.name!r} has no translation part to measure")
    return [c for p in parts for c in range(p.start, p.stop)]


def data_magnitude(
    demos: Sequence[Demo], speed: float, layout: ActionLayout, horizon: int, *, seed: int = 0, draws: int = 4
) -> float:
    """Mean translation norm of the re-timed target chunks, over every valid observation of ``draws`` re-timings."""
    cols = _translation_cols(layout)
    rng = np.random.default_rng(seed)
    mags = []
    for d in demos:
        for _ in range(draws):
            r = retime(d.actions, speed, layout, rng=rng, boundaries=d.bounds, validate=False)
            norms = np.linalg.norm(r.actions[:, cols], axis=1)
            # Chunk mean from every valid start, by a cumulative sum (a chunk is cut at the episode end).
            c = np.concatenate([[0.0], np.cumsum(norms)])
            starts = np.flatnonzero(r.valid)
            ends = np.minimum(starts + horizon, len(norms))
            mags.append((c[ends] - c[starts]) / (ends - starts))
    return float(np.concatenate(mags).mean())


@torch.inference_mode()
def speed_magnitudes(
    policy: Any,
    demos: Sequence[Demo],
    speeds: Sequence[float],
    layout: ActionLayout,
    *,
    num_obs: int = 256,
    seed: int = 0,
    batch: int = 128,
) -> dict[str, Any]:
    """The magnitude table of a trained policy on held-out demonstrations.

    Args:
        policy: a :class:`~tempovla.policy.model.TempoPolicy`.
        demos: held-out demonstrations (never trained on).
        speeds: commanded speeds; 1.0 is added as the reference if absent.
        layout: the action layout (which columns are translation).
        num_obs: observations drawn uniformly over the held-out frames.
        seed: picks the observations and the shared starting noise.
        batch: observations per ``sample_actions`` call.

    Returns:
        ``{"per_speed": [{"speed", "magnitude", "magnitude_ratio", "data_magnitude", "data_magnitude_ratio",
        "error"}...], "aggregated": {"max_rel_error", "num_obs"}}``; ``error = |magnitude_ratio - s| / s``.
    """
    cols = _translation_cols(layout)
    speeds = sorted({float(s) for s in speeds} | {1.0})
    rng = np.random.default_rng(seed)
    frames = [(i, t) for i, d in enumerate(demos) for t in range(len(d.actions))]
    pick = rng.choice(len(frames), size=min(num_obs, len(frames)), replace=False)
    obs_idx = [frames[k] for k in pick]
    c = policy.config
    lag = int(getattr(c, "history_lag", 0))

    def inputs_at(s: float) -> dict[str, Any]:
        # a policy with observation history at speed s: the 1x frame lag * s frames back, as a re-timed copy has it
        return stack_inputs([demos[i].inputs(t, max(int(t - lag * s), 0) if lag else None) for i, t in obs_idx])

    shared = None if lag else inputs_at(1.0)
    noise = torch.from_numpy(rng.standard_normal((len(obs_idx), c.horizon, c.action_dim)).astype(np.float32))
    mags = {}
    for s in speeds:
        inputs = shared if shared is not None else inputs_at(s)
        out = []
        for lo in range(0, len(obs_idx), batch):
            sl = slice(lo, lo + batch)
            obs = {k: v[sl] for k, v in inputs.items()}
            out.append(policy.sample_actions(obs, speed=s, noise=noise[sl]))
        actions = torch.cat(out).numpy()
        mags[s] = float(np.linalg.norm(actions[..., cols], axis=-1).mean())
    data = {s: data_magnitude(demos, s, layout, c.horizon, seed=seed) for s in speeds}
    rows = []
    for s in speeds:
        ratio = mags[s] / mags[1.0]
        rows.append(
            {
                "speed": s,
                "magnitude": mags[s],
                "magnitude_ratio": ratio,
                "data_magnitude": data[s],
                "data_magnitude_ratio": data[s] / data[1.0],
                "error": abs(ratio - s) / s,
            }
        )
    return {"per_speed": rows, "aggregated": {"max_rel_error": max(r["error"] for r in rows), "num_obs": len(obs_idx)}}


def format_probe_table(result: dict[str, Any], title: str = "") -> str:
    """A markdown table of :func:`speed_magnitudes`."""
    lines = [f"**{title}**", ""] if title else []
    lines += [
        "| speed s | predicted magnitude | magnitude ratio | data magnitude ratio | abs(ratio - s) / s |",
        "|---:|---:|---:|---:|---:|",
    ]
    for r in result["per_speed"]:
        lines.append(
            f"| {format_speed(r['speed'])} | {r['magnitude']:.4f} | {r['magnitude_ratio']:.3f} "
            f"| {r['data_magnitude_ratio']:.3f} | {100 * r['error']:.1f}% |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    from tempovla.policy.train import load_policy, prepare_data, run_config

    p = argparse.ArgumentParser(prog="python -m tempovla.policy.speed_probe", description=__doc__.splitlines()[0])
    p.add_argument("run", help="a run directory of tempovla train")
    p.add_argument("--data", help="held-out demonstrations (default: the run's --holdout split of its own data)")
    p.add_argument("--speeds", default=None, help="commanded speeds (default: the run's training speeds)")
    p.add_argument("--num-obs", type=int, default=256)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        from tempovla.policy.config import TrainConfig

        model_cfg, train_cfg = run_config(Path(args.run))
        if args.data:
            train_cfg = TrainConfig.from_dict({**train_cfg.to_dict(), "data": args.data, "holdout": 0})
            held, _, layout = prepare_data(train_cfg, model_cfg)
        else:
            _, held, layout = prepare_data(train_cfg, model_cfg)
            if not held:
                raise ValueError(f"{args.run}: trained without --holdout; pass --data with held-out demonstrations")
        speeds = tuple(sorted(parse_speeds(args.speeds))) if args.speeds else train_cfg.speeds
        policy = load_policy(Path(args.run))
        result = speed_magnitudes(policy, held, speeds, layout, num_obs=args.num_obs, seed=args.seed)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    result["run"] = str(args.run)
    result["conditioning"] = model_cfg.conditioning
    print(json.dumps(result) if args.json else format_probe_table(result, f"{args.run} ({model_cfg.conditioning})"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
