"""Serve your own model with tempovla's protocol, then evaluate it like any tempovla policy (docs/own_policy.md).

The adapter is the part between the two ``# ---`` lines: a model object with ``config`` (the chunk's noise shape and
the cameras) and ``sample_actions(obs, speed=, num_steps=, noise=)``, plus the metadata the evaluator reads (speeds,
cameras, the observation keys the state is made of). :class:`tempovla.serve.server.PolicyServer` does the rest: the
websocket, validation, batching, the speed-range rule, seeded noise. Replace ``ReachAbove`` by your model.

``ReachAbove`` is a stand-in that needs no training: it moves the gripper to 10 cm above the task's first object,
each step's translation scaled by the commanded speed (so a 1.5x chunk moves 1.5x as far). It never grasps, so it
succeeds at nothing; it exercises the plumbing (and shows ``state_keys``: it reads the end effector and the object
from LIBERO's own observation keys)::

    python examples/own_policy_server.py --port 8770 --object alphabet_soup_1 &
    tempovla eval --policy mine=ws://127.0.0.1:8770 --suite libero_object --tasks 0 --episodes-per-task 2 \\
        --speeds 0.5,1,1.5 --max-steps 40 --json runs/mine.json
"""

from __future__ import annotations

import argparse
import asyncio
import signal
from dataclasses import dataclass

import numpy as np
import torch

from tempovla.serve.server import PolicyServer

HORIZON, ACTION_DIM = 10, 7
MAX_STEP_M = 0.05  # LIBERO's OSC_POSE: a translation action of 1 moves the end effector about 5 cm per step


# ----------------------------------------------------------------------------------------------------- the adapter
@dataclass(frozen=True)
class ModelShape:
    horizon: int = HORIZON  # the noise the server draws per request: (horizon, action_dim)
    action_dim: int = ACTION_DIM
    image_keys: tuple[str, ...] = ()  # cameras sent as images/<key> (rendered by the evaluator at image_size)


class ReachAbove:
    config = ModelShape()

    def sample_actions(self, obs, *, speed, num_steps=None, noise=None) -> torch.Tensor:
        """(B, H, 7) actions for a batch: obs["state"] (B, 6) = eef position, object-to-eef offset."""
        state = np.asarray(obs["state"], dtype=np.float64)
        target = state[:, 3:6] + np.array([0.0, 0.0, 0.10])  # offset from the eef to 10 cm above the object
        chunk = np.zeros((len(state), HORIZON, ACTION_DIM), np.float32)
        for t in range(HORIZON):  # open loop: assume each step moves what it commands
            step = np.clip(target / MAX_STEP_M, -0.5, 0.5) * speed.numpy()[:, None]  # half speed at 1x
            chunk[:, t, :3], chunk[:, t, 6] = step, -1.0  # gripper open
            target = target - step * MAX_STEP_M
        return torch.from_numpy(chunk)


def metadata(obj: str) -> dict:
    speeds = [0.5, 0.75, 1.0, 1.25, 1.5]
    state_keys = [["robot0_eef_pos", 3], [f"{obj}_to_eef_pos", 3]]
    return {"run": "reach_above", "checkpoint": f"reach_above:{obj}", "layout": "libero", "training_speeds": speeds,
            "horizon": HORIZON, "action_dim": ACTION_DIM, "state_dim": 6, "state_keys": state_keys, "image_keys": [],
            "image_size": None, "conditioning": "scaled", "speed_range": [speeds[0], speeds[-1]],
            "out_of_range": "error", "num_inference_steps": 1}  # fmt: skip


# ----------------------------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8770, help="TCP port (0 = any free port)")
    p.add_argument("--object", default="alphabet_soup_1", help="LIBERO object to reach (libero_object task 0's)")
    args = p.parse_args(argv)
    server = PolicyServer(ReachAbove(), metadata(args.object), host=args.host, port=args.port)

    async def serve() -> None:
        stop = asyncio.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            asyncio.get_running_loop().add_signal_handler(sig, stop.set)
        task = asyncio.create_task(server.serve_async(stop))
        while not server._ready.is_set() and not task.done():
            await asyncio.sleep(0.01)
        print(f"listening on {server.url}", flush=True)
        await task

    asyncio.run(serve())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
