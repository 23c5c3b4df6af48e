"""Cost of LIBERO's two 128x128 cameras (agentview, robot0_eye_in_hand) per env step on CPU, four envs in one run.

    MUJOCO_GL=egl python benchmarks/bench_render.py [--suite libero_object] [--task 0] [--steps 50] [--chunk 5]

  state     ``make_env(images=False)``: no renderer at all, the baseline.
  default   ``make_env(images=True)``: robosuite's own offscreen context (640x480 buffer, 4x multisampling, 4096 shadow
            map, every visual mesh at full resolution).
  fast      the same env after ``tempovla.sim.render.fast_offscreen`` (no multisampling, buffer = camera size, no
            shadow map, meshes clustered in ``--cell`` metre cells, frustum culling).
  request   the fast env rendering on request as a rollout asks it to: the cameras only on the last step of each
            ``--chunk`` (what a chunked policy reads; ``tempovla eval`` executes 5 actions a chunk by default).

The three envs start from the same fixed initial state and take the same fixed small action; the steps are split into
``--rounds`` rounds taken in turn by each env (rotating the order), so a change in the machine's load (the cores may be
shared) weighs on all three alike. Prints ms per env step, the rendering's share (camera env minus state env), the
ratios fast/state, request/state and default/fast, and the default and fast images compared pixel by pixel at the same
states (the final MuJoCo states must be identical), with the orientation check: the fast image must be nearest the
default one unflipped, not flipped on H, W or both; the request env's last images must equal the fast env's bit for
bit. Targets: fast - state <= 10 ms per step; a rollout step with the cameras (request) <= 2x the state-only step.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

import numpy as np

from tempovla.quiet import QUIET_ENV

CAMERAS = ("agentview_rgb", "eye_in_hand_rgb")  # tempovla's upright camera keys
ACTION = np.array([0.1, 0.05, -0.1, 0.0, 0.0, 0.0, -1.0])
FLIPS = {"none": (), "H": (0,), "W": (1,), "H+W": (0, 1)}


def _bind(env: Any) -> None:
    """Make ``env``'s GL context current: robosuite binds it only when it creates it, so with two camera envs in one
    process the second one's context would be current while the first renders."""
    ctx = env.sim._render_context_offscreen
    if ctx is not None:
        ctx.gl_ctx.make_current()


def _time_renders(env: Any, seconds: dict[str, float], name: str) -> None:
    """Add the wall time of every ``sim.render`` call of ``env`` (one per camera per step) to ``seconds[name]``."""
    render = env.sim.render

    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return render(*args, **kwargs)
        finally:
            seconds[name] += time.perf_counter() - t0

    env.sim.render = timed


def compare(default: np.ndarray, fast: np.ndarray) -> dict[str, Any]:
    """Per-pixel difference of two ``(H, W, 3)`` uint8 images, and their difference under each flip of ``fast``."""
    a, b = default.astype(np.int16), fast.astype(np.int16)
    diff = np.abs(a - b)
    flipped = {name: float(np.abs(a - np.flip(b, axis=axes)).mean()) for name, axes in FLIPS.items()}
    return {
        "shape": list(fast.shape),
        "mad": float(diff.mean()),
        "max": int(diff.max()),
        "frac_over_16": float((diff.max(axis=-1) > 16).mean()),
        "mad_by_flip": flipped,
        "same_orientation": min(flipped, key=flipped.get) == "none",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suite", default="libero_object")
    parser.add_argument("--task", type=int, default=0)
    parser.add_argument("--steps", type=int, default=50, help="env steps per env (after 10 settle steps)")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds the steps are split into")
    parser.add_argument("--chunk", type=int, default=5, help="actions a chunk of the request env (its render period)")
    parser.add_argument("--cell", type=float, default=None, help="clustering cell in metres (0: meshes unchanged)")
    parser.add_argument("--samples", type=int, default=0, help="multisampling of the fast env")
    parser.add_argument("--no-cull", action="store_true", help="no frustum culling in the fast env")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    os.environ.setdefault(QUIET_ENV, "1")  # LIBERO's [info] lines would land in the printed table / JSON
    from tempovla.sim.render import DEFAULT_CELL, fast_offscreen, offscreen_settings, pick_gl_backend

    if "MUJOCO_GL" not in os.environ:
        pick_gl_backend(apply=True)  # before robosuite is imported: it reads MUJOCO_GL once
    from tempovla.sim.env import SETTLE_STEPS, init_states, make_env

    cell = DEFAULT_CELL if args.cell is None else args.cell
    envs, build = {}, {}
    if args.chunk < 1:
        parser.error(f"--chunk must be >= 1, got {args.chunk}")
    if args.steps % args.chunk:
        parser.error(f"--steps {args.steps} is no multiple of --chunk {args.chunk} (the last step must render)")
    for name in ("state", "default", "fast", "request"):
        t0 = time.perf_counter()
        envs[name] = make_env(args.suite, args.task, images=name != "state", fast_render=False)
        if name in ("fast", "request"):
            fast_offscreen(envs[name], cell=cell or None, cull=not args.no_cull, samples=args.samples)
        build[name] = time.perf_counter() - t0
    init = init_states(args.suite, args.task)[0]
    first: dict[str, dict[str, np.ndarray]] = {}
    for name, env in envs.items():
        _bind(env)
        first[name] = env.reset(init, settle_steps=SETTLE_STEPS)
    in_render = dict.fromkeys(envs, 0.0)
    for name in ("default", "fast", "request"):
        _time_renders(envs[name], in_render, name)
    chunks = np.array_split(np.arange(args.steps), max(1, min(args.rounds, args.steps)))
    n_envs = len(envs)
    seconds = dict.fromkeys(envs, 0.0)
    cpu = dict.fromkeys(envs, 0.0)  # CPU time of all the process's threads (llvmpipe's too): less load-dependent
    last = dict(first)
    order = list(envs)
    for r, chunk in enumerate(chunks):
        for name in order[r % n_envs :] + order[: r % n_envs]:
            env = envs[name]
            _bind(env)
            t0, c0 = time.perf_counter(), time.process_time()
            for i in chunk:
                if name == "request":
                    last[name] = env.step(ACTION, render=(i + 1) % args.chunk == 0)[0]
                else:
                    last[name] = env.step(ACTION)[0]
            seconds[name] += time.perf_counter() - t0
            cpu[name] += time.process_time() - c0
    ms = {name: 1e3 * s / args.steps for name, s in seconds.items()}
    render_ms = {name: 1e3 * s / args.steps for name, s in in_render.items() if name != "state"}
    cpu_ms = {name: 1e3 * s / args.steps for name, s in cpu.items()}
    states = {name: env.get_sim_state() for name, env in envs.items()}
    same_state = all(np.array_equal(states["state"], s) for s in states.values())
    images = {
        when: {cam: compare(obs["default"][cam], obs["fast"][cam]) for cam in CAMERAS}
        for when, obs in (("after_reset", first), ("after_steps", last))
    }
    ctx = envs["fast"].sim._render_context_offscreen
    result = {
        "suite": args.suite,
        "task": args.task,
        "steps": args.steps,
        "backend": os.environ.get("MUJOCO_GL"),
        "cell_m": cell,
        "cull": not args.no_cull,
        "build_s": build,
        "ms_per_step": ms,
        "render_ms_per_step": {"default": ms["default"] - ms["state"], "fast": ms["fast"] - ms["state"]},
        "sim_render_ms_per_step": render_ms,
        "cpu_ms_per_step": cpu_ms,
        "load_average": os.getloadavg()[0],
        "fast_over_state": ms["fast"] / ms["state"],
        "chunk": args.chunk,
        "request_over_state": ms["request"] / ms["state"],
        "request_images_equal_fast": all(np.array_equal(last["request"][c], last["fast"][c]) for c in CAMERAS),
        "default_over_fast": ms["default"] / ms["fast"],
        "settings": {name: offscreen_settings(envs[name].sim.model) for name in ("default", "fast", "request")},
        "triangles_per_full_frame": list(getattr(ctx, "_tempovla_triangles", (None, None))),
        "same_final_state": same_state,
        "images": images,
    }
    for env in envs.values():
        env.close()
    if args.json:
        print(json.dumps(result, indent=1))
        return
    tri = result["triangles_per_full_frame"]
    print(
        f"{args.suite} task {args.task}, {args.steps} steps, MUJOCO_GL={result['backend']}, cell {cell:g} m, "
        f"cull {not args.no_cull}, triangles {tri[0]} -> {tri[1]}"
    )
    print(f"load average {result['load_average']:.2f} on {os.cpu_count()} cores (wall times grow with it)")
    print("| env | ms / step | minus state | in sim.render | CPU ms / step | CPU minus state | offscreen settings |")
    print("|---|---:|---:|---:|---:|---:|---|")
    for name in envs:
        minus = f"{ms[name] - ms['state']:.1f}" if name != "state" else ""
        cpu_minus = f"{cpu_ms[name] - cpu_ms['state']:.1f}" if name != "state" else ""
        inside = f"{render_ms[name]:.1f}" if name in render_ms else ""
        settings = result["settings"].get(name, "")
        print(f"| {name} | {ms[name]:.1f} | {minus} | {inside} | {cpu_ms[name]:.1f} | {cpu_minus} | {settings} |")
    print(
        f"fast/state {result['fast_over_state']:.2f}x, request/state {result['request_over_state']:.2f}x "
        f"(cameras on every {args.chunk}th step), default/fast {result['default_over_fast']:.2f}x"
    )
    print(f"final MuJoCo states identical across the four envs: {same_state}")
    print(f"request env's last images equal the fast env's: {result['request_images_equal_fast']}")
    for when, cams in images.items():
        for cam, c in cams.items():
            flips = ", ".join(f"{k} {v:.1f}" for k, v in c["mad_by_flip"].items())
            print(
                f"{when} {cam} {tuple(c['shape'])}: MAD {c['mad']:.2f}, max {c['max']}, "
                f"{100 * c['frac_over_16']:.1f}% of pixels > 16; MAD by flip of fast ({flips}): "
                f"{'same orientation' if c['same_orientation'] else 'ORIENTATION DIFFERS'}"
            )


if __name__ == "__main__":
    main()
