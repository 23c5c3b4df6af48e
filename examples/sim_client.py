"""A LIBERO rollout through ``tempovla serve``, with a speed schedule.

The simulator runs here; the policy runs in the server (another process, or another machine). Each chunk boundary the
scheduler picks a speed, the client sends the observation and that speed, and the rollout executes k actions of the
returned chunk (k = 10, as on the paper's real robot). This process never imports torch.

    # terminal 1: serve a run trained on LIBERO-Object state observations
    tempovla serve --run runs/libero_object_soft_prompt
    # terminal 2
    python examples/sim_client.py --suite libero_object --task 0 --scheduler "piecewise:0-40:1.5,40-:0.75"

Prints one JSON line per episode (success, steps, the speed of every chunk, policy and wall time) and a summary.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from tempovla.serve.client import PolicyClient


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--server", default="ws://127.0.0.1:8765", help="policy server url (default %(default)s)")
    p.add_argument("--token-env", metavar="NAME", help="read the server's bearer token from this environment variable")
    p.add_argument("--suite", default="libero_object")
    p.add_argument("--task", type=int, default=0)
    p.add_argument("--episodes", type=int, default=1, help="episodes, from the task's fixed initial states in order")
    p.add_argument("--first-init", type=int, default=0, help="index of the first initial state")
    p.add_argument("--scheduler", default="piecewise:0-40:1.5,40-:0.75", help="speed schedule (tempovla schedulers)")
    p.add_argument("--execute-steps", type=int, default=10, help="k: actions executed per chunk (default 10)")
    p.add_argument("--max-steps", type=int, default=None, help="step budget at 1x (default: the suite's)")
    p.add_argument("--seed", type=int, default=None, help="base seed of the server's noise (reproducible episodes)")
    p.add_argument("--out", help="also write the episodes as JSON here")
    args = p.parse_args(argv)

    from tempovla.control.rollout import RolloutConfig, rollout
    from tempovla.control.schedulers import make_scheduler
    from tempovla.sim.env import MAX_STEPS, init_states, make_env

    token = os.environ.get(args.token_env) if args.token_env else None
    client = PolicyClient(args.server, token=token, timeout=30, retry_for=30)
    meta = client.connect()
    scheduler = make_scheduler(args.scheduler)
    # the observation naming the served model was trained on (older servers: tempovla's own)
    naming = meta.get("obs_names") or "tempovla"
    size = meta["image_size"] or 128
    env = make_env(args.suite, args.task, images=bool(meta["image_keys"]), camera_size=size, obs_names=naming)
    if not meta.get("state_keys") and env.state_dim != meta["state_dim"]:
        raise SystemExit(
            f"the served model reads a {meta['state_dim']}-dim state, {args.suite} task {args.task} gives "
            f"{env.state_dim}: serve a run trained on this task's observations"
        )
    if meta["action_dim"] != 7:
        raise SystemExit(
            f"LIBERO takes 7-dim OSC_POSE actions, the served model ({meta['layout']}) gives {meta['action_dim']}"
        )
    print(
        f"server {args.server}: layout {meta['layout']}, horizon {meta['horizon']}, training speeds "
        f"{meta['training_speeds']}; task: {env.language_instruction!r}",
        file=sys.stderr,
    )

    chunk_calls = [0]

    def policy(obs: dict, instruction: str, speed: float) -> np.ndarray:
        seed = None if args.seed is None else args.seed + chunk_calls[0]
        chunk_calls[0] += 1
        return client.infer(obs, instruction, speed, seed=seed)

    states = init_states(args.suite, args.task)
    config = RolloutConfig(
        execute_steps=args.execute_steps, max_steps=args.max_steps or MAX_STEPS[args.suite], record_path=False
    )
    episodes = []
    t0 = time.perf_counter()
    for i in range(args.episodes):
        init = states[(args.first_init + i) % len(states)]
        ep = rollout(env, policy, init, scheduler=scheduler, config=config)
        ep["init_index"] = (args.first_init + i) % len(states)
        episodes.append(ep)
        print(
            json.dumps(
                {k: ep[k] for k in ("init_index", "success", "steps", "chunk_speeds", "policy_s", "wall_s", "error")}
            )
        )
    env.close()
    client.close()
    n_chunks = sum(len(e["chunk_speeds"]) for e in episodes)
    policy_s = sum(e["policy_s"] for e in episodes)
    print(
        f"{sum(e['success'] for e in episodes)}/{len(episodes)} successes, {n_chunks} chunks, "
        f"{1000 * policy_s / max(n_chunks, 1):.1f} ms per chunk round trip, {time.perf_counter() - t0:.1f} s, "
        f"reconnects {client.reconnects}",
        file=sys.stderr,
    )
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"args": vars(args), "episodes": episodes}, f, indent=2)
    return 0 if all(e["error"] is None for e in episodes) else 1


if __name__ == "__main__":
    sys.exit(main())
