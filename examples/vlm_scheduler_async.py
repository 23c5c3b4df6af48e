"""The VLM speed scheduler in a LIBERO rollout, synchronous vs asynchronous: the wall-clock time async saves.

Runs one trained policy on the same episodes twice, with the VLM scheduler asked every 2 chunks (the paper's cadence):
once synchronously (the rollout waits at the chunk boundary for the answer, as in the paper) and once asynchronously
(the request runs beside execution; its answer applies from the next chunk boundary after it arrives). The model is a
real small language model (SmolLM2-135M) behind llama.cpp's OpenAI-compatible server on loopback, its answers
constrained to the allowed speeds: this measures plumbing and latency, not the quality of a schedule (a text model
cannot see the scene). Set ``TEMPOVLA_LLM_PYTHON`` first (see ``tempovla.control.local_llm``).

Usage:  python examples/vlm_scheduler_async.py RUN [--episodes 2] [--max-steps 150] [--task 0]
"""

from __future__ import annotations

import argparse
import json

from tempovla.control.local_llm import LocalLLMServer
from tempovla.control.rollout import RolloutConfig, rollout
from tempovla.control.vlm import VLMScheduler
from tempovla.policy.adapter import TorchChunkPolicy
from tempovla.policy.train import load_policy
from tempovla.sim.env import init_states, make_env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run")
    ap.add_argument("--suite", default="libero_object")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--max-steps", type=int, default=150)
    args = ap.parse_args()
    policy = TorchChunkPolicy(load_policy(args.run))
    env = make_env(args.suite, args.task)
    states = init_states(args.suite, args.task)
    cfg = RolloutConfig(max_steps=args.max_steps, scale_budget=False, record_path=False)
    rows = []
    with LocalLLMServer() as server:
        for mode in ("sync", "async"):
            sched = VLMScheduler(
                base_url=server.base_url,
                model="smollm2",
                every=2,
                timeout=30,
                constrain="grammar",
                asynchronous=mode == "async",
            )
            for ep in range(args.episodes):
                policy.reseed(ep)
                out = rollout(env, policy, states[ep], scheduler=sched, config=cfg)
                st = out["scheduler"]
                rows.append(
                    {
                        "mode": mode,
                        "episode": ep,
                        "steps": out["steps"],
                        "wall_s": out["wall_s"],
                        "blocked_s": st["blocked_s"],
                        "requests": st["requests"],
                        "answers": st["answers"],
                        "faults": st["fault_count"],
                        "mean_latency_s": st["mean_latency_s"],
                        "chunk_speeds": out["chunk_speeds"],
                    }
                )
            sched.close()
    env.close()
    for mode in ("sync", "async"):
        sel = [r for r in rows if r["mode"] == mode]
        wall = sum(r["wall_s"] for r in sel)
        steps = sum(r["steps"] for r in sel)
        print(
            f"{mode:5s}: {steps} steps in {wall:.1f} s wall ({1000 * wall / steps:.1f} ms/step), waited for the VLM "
            f"{sum(r['blocked_s'] for r in sel):.1f} s, {sum(r['requests'] for r in sel)} requests, "
            f"{sum(r['answers'] for r in sel)} answers, {sum(r['faults'] for r in sel)} faults"
        )
    sync = [r for r in rows if r["mode"] == "sync"]
    asyn = [r for r in rows if r["mode"] == "async"]
    per_step = [sum(r["wall_s"] for r in x) / sum(r["steps"] for r in x) for x in (sync, asyn)]
    print(f"async saves {100 * (1 - per_step[1] / per_step[0]):.0f}% of the wall-clock time per step")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
