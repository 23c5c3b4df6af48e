"""Small synthetic LIBERO-like demonstrations: reach a goal, close the gripper, lift.

For tests and quick checks only; real results use the testbed's generated libero_object data. Actions follow the LIBERO
layout (translation, axis-angle rotation, gripper -1 open / +1 close) and integrate into the state the way OSC_POSE
does (0.05 m per unit of translation), so a policy must read its progress off the state, as on the real task.
"""

from __future__ import annotations

import numpy as np

from tempovla.data.episodes import Episode

#: Metres of end-effector travel per unit of translation action (LIBERO's OSC_POSE scaling).
METRES_PER_UNIT = 0.05


def reach_episodes(
    n: int,
    *,
    seed: int = 0,
    tasks: tuple[str, ...] = ("lift the red block", "lift the blue block"),
    image_size: int = 0,
) -> list[Episode]:
    """``n`` episodes; ``obs/state`` is ``(T, 10)`` float32 = eef position (3), goal (3), gripper (1), task one-hot
    padded to 3; with ``image_size`` > 0 also ``obs/agentview_rgb`` ``(T, s, s, 3)`` uint8 (a dot at the eef)."""
    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(n):
        task = i % len(tasks)
        pos = rng.uniform([-0.15, -0.15, 0.05], [0.15, 0.15, 0.15])
        goal = rng.uniform([-0.15, -0.15, 0.0], [0.15, 0.15, 0.03])
        gain = rng.uniform(0.8, 1.2)  # demonstrators differ in pace
        actions, states = [], []
        grip = -1.0
        phase, hold = 0, 0
        while len(actions) < 400:
            state = np.concatenate([pos, goal, [grip], np.eye(3)[task]])
            a = np.zeros(7)
            if phase == 0:  # reach: a saturating proportional move, fast far away, slowing near the goal
                delta = goal - pos
                dist = np.linalg.norm(delta)
                speed = min(0.3 * gain, 4.0 * dist)
                a[:3] = delta / max(dist, 1e-9) * speed
                a[5] = 0.05 * gain  # a slow yaw while reaching, so the rotation channel is exercised
                if dist < 0.004:
                    phase = 1
            elif phase == 1:  # close the gripper and wait for it
                grip = 1.0
                hold += 1
                if hold >= 5:
                    phase = 2
            elif phase == 2:  # lift
                a[2] = 0.3 * gain
                if pos[2] > goal[2] + 0.15:
                    break
            a[6] = grip
            actions.append(a)
            states.append(state)
            pos = pos + METRES_PER_UNIT * a[:3]
        obs = {"state": np.asarray(states, dtype=np.float32)}
        if image_size:
            obs["agentview_rgb"] = _render(np.asarray(states), image_size)
        episodes.append(Episode(f"demo_{i}", np.asarray(actions), obs, None, {"language_instruction": tasks[task]}))
    return episodes


def _render(states: np.ndarray, size: int) -> np.ndarray:
    """A top view: the eef as a bright dot, the goal as a dim one."""
    img = np.zeros((len(states), size, size, 3), dtype=np.uint8)
    for t, s in enumerate(states):
        for xy, ch, val in ((s[:2], 0, 255), (s[3:5], 1, 160)):
            u, v = ((xy + 0.2) / 0.4 * (size - 1)).clip(0, size - 1).astype(int)
            img[t, max(0, v - 1) : v + 2, max(0, u - 1) : u + 2, ch] = val
    return img
