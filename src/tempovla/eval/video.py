"""Videos of evaluation episodes (``tempovla eval --videos DIR``).

An evaluation runs without cameras (a state policy; rendering costs 5 to 10x the simulation). A chosen episode is
re-run afterwards with the agent-view camera on: the same initial state, the same policy noise seed and the same
commanded speeds give the same actions, since rendering does not touch the physics. The recorded episode's steps and
success are returned beside the evaluation's, so a mismatch would show.

Needs ``imageio`` with its ffmpeg plugin (``pip install 'tempovla[plot]'``) and an OpenGL back end for MuJoCo
(``MUJOCO_GL=egl``, the default set here, or ``osmesa``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tempovla.common import atomic_path
from tempovla.data.obs_names import SCENE_VIEW


def write_video(frames: Sequence[np.ndarray], path: str | os.PathLike, *, fps: int = 20) -> Path:
    """Write uint8 ``(H, W, 3)`` frames to an mp4, atomically (a temporary name, then a rename)."""
    if len(frames) == 0:
        raise ValueError(f"no frames to write to {path}")
    shapes = {np.asarray(f).shape for f in frames}
    if len(shapes) != 1 or len(next(iter(shapes))) != 3 or next(iter(shapes))[2] != 3:
        raise ValueError(f"frames must all be (H, W, 3) images of one size, got shapes {sorted(shapes)}")
    try:
        import imageio.v2 as imageio
    except ImportError as exc:
        raise ImportError("videos need imageio and imageio-ffmpeg: pip install 'tempovla[plot]'") from exc
    path = Path(path)
    # an interrupted or failed encode leaves nothing behind, not even the temporary; the temporary keeps the .mp4
    # ffmpeg chooses its container by; macro_block_size=1 keeps odd sizes as they are instead of resizing with a warning
    with atomic_path(path, keep_suffix=True) as tmp:
        with imageio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264", quality=7, macro_block_size=1) as w:
            for frame in frames:
                w.append_data(np.ascontiguousarray(frame, dtype=np.uint8))
    return path


class _Filming:
    """Wraps an env and keeps the agent-view frame of every observation."""

    def __init__(self, env: Any, key: str = SCENE_VIEW) -> None:
        self.env, self.key, self.frames = env, key, []

    #: the film needs every step's frame
    renders_on_request = False

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def reset(self, init_state: np.ndarray, **kwargs: Any) -> dict:
        obs = self.env.reset(init_state, **kwargs)
        self.frames = [obs[self.key]]
        return obs

    def step(self, action: np.ndarray):
        obs, reward, done, info = self.env.step(action)
        self.frames.append(obs[self.key])
        return obs, reward, done, info


def record_episode(
    run: str | os.PathLike,
    *,
    suite: str,
    task: int,
    episode: int,
    condition: str,
    out: str | os.PathLike,
    seed: int = 0,
    execute_steps: int = 5,
    max_steps: int | None = None,
    controller: str = "default",
    camera_size: int = 256,
    object_keys: Sequence[str] = (),
    settle_steps: int = 10,
    obs_names: str | None = None,
    num_inference_steps: int = 10,
) -> dict:
    """Re-run one evaluation episode with the camera on and write it as an mp4; returns the episode's record."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from tempovla.control.rollout import RolloutConfig, rollout
    from tempovla.control.schedulers import make_scheduler
    from tempovla.eval.jobs import episode_seed
    from tempovla.policy.adapter import TorchChunkPolicy
    from tempovla.policy.train import load_policy
    from tempovla.sim.controller import make_controlled_env
    from tempovla.sim.env import MAX_STEPS, init_states

    model = load_policy(run)
    lo, hi = model.config.speed_range
    # a single-speed baseline filmed at another speed (--single-speed-everywhere) runs at its own, as in the eval
    policy = TorchChunkPolicy(
        model, num_inference_steps=num_inference_steps, out_of_range="clamp" if lo == hi else None
    )
    policy.reseed(episode_seed(seed, task, episode))
    naming = obs_names or model.config.obs_names
    env = make_controlled_env(suite, task, controller, images=True, camera_size=camera_size, obs_names=naming)
    filming = _Filming(env)  # the scene view: upright whatever the policy's naming
    try:
        states = init_states(suite, task)
        rec = rollout(
            filming,
            policy,
            states[episode % len(states)],
            scheduler=make_scheduler(condition, object_keys=list(object_keys)),
            config=RolloutConfig(
                execute_steps=execute_steps, max_steps=max_steps or MAX_STEPS[suite], settle_steps=settle_steps
            ),
        )
        path = write_video(filming.frames, out)
    finally:
        env.close()
    return {"video": str(path), "success": rec["success"], "steps": rec["steps"], "frames": len(filming.frames)}
