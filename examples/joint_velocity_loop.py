"""The paper's real-robot setup in simulation: 8-dim joint-velocity + gripper actions, a fixed-rate control loop that
never blocks on the network, chunks from ``tempovla serve`` re-queried every k = 10 steps.

The loop runs at ``--rate`` Hz. Every tick it reads the arm, asks the :class:`~tempovla.serve.client.ChunkBroker` for
the next action without waiting (``act(obs, block=False)``) and commands it. When the next chunk is late, the arm gets
a safe hold action instead (zero joint velocity, the gripper kept where it was commanded) and the tick is counted.
Speeds can change at any time (here: a schedule by elapsed seconds); they apply from the next chunk on.

Nothing here is specific to the simulator except :class:`SimJointVelocityArm`: replace it with a class that has the
same three methods (``read``, ``command``, ``close``) around your arm's driver (for a Franka, e.g. a libfranka
joint-velocity motion generator) and the loop is unchanged.

    # 1. a joint-velocity policy: scripted joint-space demos in the simulator, then a tiny 8-dim model (a few minutes)
    python examples/joint_velocity_loop.py --make-run runs/joint_velocity
    # 2. serve it
    tempovla serve --run runs/joint_velocity --port 8766
    # 3. the control loop (20 Hz, prefetching 3 steps ahead, 1.0x then 1.5x after 5 s)
    python examples/joint_velocity_loop.py --server ws://127.0.0.1:8766 --seconds 15 --prefetch 3 --speeds 0:1,5:1.5
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Protocol

import numpy as np

#: The paper's real-robot layout: 7 joint velocities and one gripper command (-1 open, +1 close).
ACTION_DIM = 8
INSTRUCTION = "move the arm to the pre-grasp pose and close the gripper"


class ArmDriver(Protocol):
    """What the control loop needs from an arm."""

    def read(self) -> dict[str, np.ndarray]:
        """The current observation; ``state`` is what the policy reads (joint positions, gripper, end effector)."""
        ...

    def command(self, action: np.ndarray) -> None:
        """Apply one 8-dim action (7 joint velocities in [-1, 1] of the limit, gripper -1 / +1) for one tick."""
        ...

    def close(self) -> None: ...


class SimJointVelocityArm:
    """A Panda in a LIBERO scene under robosuite's ``JOINT_VELOCITY`` controller (the paper's action space).

    ``state`` = joint positions (7) + gripper finger positions (2) + end-effector position (3), float32.
    """

    def __init__(self, suite: str = "libero_object", task: int = 0, init_index: int = 0) -> None:
        from tempovla.sim.env import configure_libero, init_states, task_info

        configure_libero()
        from libero.libero.envs.env_wrapper import ControlEnv

        info = task_info(suite, task)
        self._env = ControlEnv(
            bddl_file_name=info.bddl_file,
            controller="JOINT_VELOCITY",
            use_camera_obs=False,
            has_renderer=False,
            has_offscreen_renderer=False,
            hard_reset=False,
            ignore_done=True,
        )
        self._init = init_states(suite, task)
        self.reset(init_index)

    def reset(self, init_index: int = 0) -> dict[str, np.ndarray]:
        self._env.reset()
        self._obs = self._env.set_init_state(self._init[init_index % len(self._init)])
        return self.read()

    def read(self) -> dict[str, np.ndarray]:
        o = self._obs
        state = np.concatenate([o["robot0_joint_pos"], o["robot0_gripper_qpos"], o["robot0_eef_pos"]])
        return {"state": state.astype(np.float32), "joint_pos": np.asarray(o["robot0_joint_pos"], np.float64)}

    def command(self, action: np.ndarray) -> None:
        self._obs, _, _, _ = self._env.step(np.asarray(action, dtype=np.float64))

    def close(self) -> None:
        self._env.close()


def hold_action(last: np.ndarray | None) -> np.ndarray:
    """Zero joint velocity with the gripper kept at its last command: the arm stops, a grasped object stays held."""
    hold = np.zeros(ACTION_DIM)
    hold[7] = -1.0 if last is None else float(last[7])
    return hold


def parse_speed_schedule(text: str) -> list[tuple[float, float]]:
    """``"0:1,5:1.5,10:0.75"`` -> ``[(0.0, 1.0), (5.0, 1.5), (10.0, 0.75)]`` (seconds from the start, speed)."""
    out = []
    for item in text.split(","):
        t, _, s = item.partition(":")
        try:
            out.append((float(t), float(s)))
        except ValueError:
            raise ValueError(f"bad speed schedule entry {item!r} in {text!r}: expected SECONDS:SPEED") from None
    if not out or out[0][0] != 0:
        raise ValueError(f"speed schedule {text!r} must start at 0 s")
    return sorted(out)


def control_loop(
    arm: ArmDriver,
    broker: Any,
    *,
    rate_hz: float,
    seconds: float,
    schedule: list[tuple[float, float]],
) -> dict[str, Any]:
    """Run the fixed-rate loop; returns counters (ticks, late ticks, overruns, jitter, chunks, speeds)."""
    period = 1.0 / rate_hz
    last: np.ndarray | None = None
    ticks = late = overruns = 0
    busy: list[float] = []  # seconds each tick took before sleeping: must stay below the period
    speeds_seen: list[float] = []
    t_start = time.monotonic()
    deadline = t_start
    while (now := time.monotonic()) - t_start < seconds:
        wanted = [s for t, s in schedule if t <= now - t_start][-1]
        if wanted != broker.speed:
            broker.set_speed(wanted)  # from the next chunk on
        t_tick = time.monotonic()
        obs = arm.read()
        action = broker.act(obs, block=False)  # never waits on the network
        if action is None:
            action = hold_action(last)
            late += 1
        else:
            last = action
            if not speeds_seen or speeds_seen[-1] != broker.chunk_speed:
                speeds_seen.append(broker.chunk_speed)
        arm.command(np.clip(action, -1.0, 1.0))
        ticks += 1
        busy.append(time.monotonic() - t_tick)
        deadline += period
        slack = deadline - time.monotonic()
        if slack > 0:
            time.sleep(slack)
        else:  # this tick ran over; do not try to catch up with a burst of commands
            overruns += 1
            deadline = time.monotonic()
    wall = time.monotonic() - t_start
    b = np.asarray(busy) * 1000
    return {
        "rate_hz": rate_hz,
        "ticks": ticks,
        "achieved_hz": ticks / wall,
        "late_ticks": late,
        "overruns": overruns,
        "tick_busy_ms_p50": float(np.percentile(b, 50)),
        "tick_busy_ms_p99": float(np.percentile(b, 99)),
        "tick_busy_ms_max": float(b.max()),
        "chunk_speeds": speeds_seen,
        "broker": broker.stats,
    }


# ------------------------------------------------------------------------------------------- a policy to serve
def scripted_episodes(n: int, *, seed: int = 0, suite: str = "libero_object", task: int = 0) -> list[Any]:
    """Joint-space demonstrations recorded in the simulator: a proportional move to a pre-grasp joint pose (a random
    offset from the start pose), then closing the gripper; actions in the ``joint_velocity`` layout."""
    from tempovla.data.episodes import Episode

    rng = np.random.default_rng(seed)
    arm = SimJointVelocityArm(suite, task)
    episodes = []
    for i in range(n):
        obs = arm.reset(i)
        goal = obs["joint_pos"] + rng.uniform(-0.4, 0.4, 7)
        states, actions = [], []
        closing = 0
        for _ in range(200):
            err = goal - obs["joint_pos"]
            a = np.zeros(ACTION_DIM)
            # output_max 0.5 rad/s at |a| = 1 and 20 Hz: a gain of 2 / s closes about 10% of the error per step.
            a[:7] = np.clip(4.0 * err, -1.0, 1.0)
            a[7] = -1.0
            if np.abs(err).max() < 0.03:
                a[:7] = 0.0
                a[7] = 1.0
                closing += 1
            states.append(obs["state"])
            actions.append(a)
            arm.command(a)
            obs = arm.read()
            if closing >= 10:
                break
        episodes.append(
            Episode(
                f"demo_{i}",
                np.asarray(actions),
                {"state": np.asarray(states, np.float32)},
                None,
                {"language_instruction": INSTRUCTION},
            )
        )
    arm.close()
    return episodes


def make_run(out: Path, *, episodes: int, steps: int) -> Path:
    """Record demos and train a tiny soft-prompt policy on them with the library's own training loop."""
    from tempovla.data.episodes import write_episodes
    from tempovla.policy.config import PRESETS, ModelConfig, TrainConfig
    from tempovla.policy.train import train

    out.parent.mkdir(parents=True, exist_ok=True)
    data = out.parent / f"{out.name}_demos.hdf5"
    write_episodes(data, scripted_episodes(episodes), {"layout": "joint_velocity"})
    # action_dim must match the layout; `tempovla train` has no --action-dim yet, so build the configs here.
    model_cfg = ModelConfig(conditioning="soft_prompt", action_dim=ACTION_DIM, **PRESETS["tiny"].model)
    train_cfg = TrainConfig(
        data=str(data),
        layout="joint_velocity",
        speeds=(0.5, 0.75, 1.0, 1.25, 1.5),
        **{**PRESETS["tiny"].train, "steps": steps},
    )
    train(train_cfg, model_cfg, out, progress=True)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--make-run", metavar="DIR", help="record joint-space demos and train a tiny policy into DIR, then exit"
    )
    p.add_argument("--demo-episodes", type=int, default=8, help="with --make-run: demonstrations to record")
    p.add_argument("--train-steps", type=int, default=150, help="with --make-run: optimizer steps")
    p.add_argument("--server", default="ws://127.0.0.1:8766", help="policy server url (default %(default)s)")
    p.add_argument("--token-env", metavar="NAME", help="read the server's bearer token from this environment variable")
    p.add_argument("--rate", type=float, default=20.0, help="control rate in Hz (default 20, LIBERO's)")
    p.add_argument("--seconds", type=float, default=15.0, help="how long to run the loop")
    p.add_argument("--execute-steps", type=int, default=10, help="k: actions per chunk (default 10, as in the paper)")
    p.add_argument("--prefetch", type=int, default=3, help="request the next chunk this many steps early (0: off)")
    p.add_argument(
        "--speeds", default="0:1,5:1.5,10:0.75", help="speed schedule SECONDS:SPEED,... (default %(default)s)"
    )
    p.add_argument("--out", help="write the loop's counters as JSON here")
    args = p.parse_args(argv)

    if args.make_run:
        run = make_run(Path(args.make_run), episodes=args.demo_episodes, steps=args.train_steps)
        print(f"trained {run}; serve it with: tempovla serve --run {run} --port 8766")
        return 0

    from tempovla.serve.client import ChunkBroker, PolicyClient

    schedule = parse_speed_schedule(args.speeds)
    token = os.environ.get(args.token_env) if args.token_env else None
    client = PolicyClient(args.server, token=token, timeout=5.0, retry_for=10.0)
    meta = client.connect()
    if meta["action_dim"] != ACTION_DIM or meta["layout"] != "joint_velocity":
        raise SystemExit(
            f"the served model gives {meta['action_dim']}-dim {meta['layout']} actions; this loop needs "
            f"the {ACTION_DIM}-dim joint_velocity layout"
        )
    if meta["horizon"] < args.execute_steps + args.prefetch:
        print(
            f"note: horizon {meta['horizon']} < k {args.execute_steps} + prefetch {args.prefetch}: a prefetched chunk "
            f"starts {args.prefetch} actions in, so each chunk runs {meta['horizon'] - args.prefetch} steps",
            file=sys.stderr,
        )
    arm = SimJointVelocityArm()
    if meta["state_dim"] != arm.read()["state"].shape[0]:
        raise SystemExit(
            f"the served model reads a {meta['state_dim']}-dim state, this arm gives {arm.read()['state'].shape[0]}"
        )
    broker = ChunkBroker(
        client, INSTRUCTION, execute_steps=args.execute_steps, speed=schedule[0][1], prefetch=args.prefetch
    )
    try:
        result = control_loop(arm, broker, rate_hz=args.rate, seconds=args.seconds, schedule=schedule)
    finally:
        broker.close()
        arm.close()
        client.close()
    print(json.dumps(result))
    print(
        f"{result['ticks']} ticks at {result['achieved_hz']:.1f} Hz (asked {args.rate:g}), {result['late_ticks']} held "
        f"for a late chunk, {result['overruns']} overruns, tick p99 {result['tick_busy_ms_p99']:.1f} ms, "
        f"{result['broker']['chunks']} chunks, speeds {result['chunk_speeds']}",
        file=sys.stderr,
    )
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
