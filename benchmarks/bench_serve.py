"""Load and soak benchmark of ``tempovla serve`` on loopback.

A real server process (``python -m tempovla.serve.cli``) serves a real checkpoint; each client is its own process (as
each robot would be) using the light client (:class:`tempovla.serve.client.PolicyClient`), sending requests back to
back.

Phases:

1. latency with 1 client, then with 4 concurrent clients: p50 / p99 of the client-side round trip;
   target (issue 7): ``p99(4 clients) <= 2 * p99(1 client) + 3 * compute``, where ``compute`` is the model's own time
   per request (the median server-side ``infer_ms`` of the 1-client phase), measured in the same run;
2. soak for ``--duration`` seconds: 4 clients, random states and speeds, and every 50 requests each client sends one
   malformed frame and reconnects (connection churn and error paths are where leaks hide). The server's resident memory
   (``/proc/PID/status`` VmRSS) is sampled every second; target: growth <= 5% from the end of the first tenth of the
   soak (allocator and caches warmed) to the end.

Usage::

    python benchmarks/bench_serve.py                         # trains a tiny run in a temp dir, 60 s soak
    python benchmarks/bench_serve.py --conditioning text     # the prompt-cache worst case
    python benchmarks/bench_serve.py --run RUN --duration 600 --out serve_bench.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from tempovla.serve.client import PolicyClient
from tempovla.serve.protocol import unpack


def tiny_run(root: Path, conditioning: str = "soft_prompt") -> Path:
    """Train the ``tiny`` preset's model shape for 3 steps on synthetic reach demos (a real checkpoint in seconds)."""
    from tempovla.data.episodes import write_episodes
    from tempovla.policy.config import PRESETS, ModelConfig, TrainConfig
    from tempovla.policy.synthetic import reach_episodes
    from tempovla.policy.train import train

    write_episodes(root / "reach.hdf5", reach_episodes(4, seed=0), compression=None)
    model_cfg = ModelConfig(conditioning=conditioning, **PRESETS["tiny"].model)
    train_cfg = TrainConfig(
        data=str(root / "reach.hdf5"), speeds=(0.5, 0.75, 1.0, 1.25, 1.5), steps=3, batch_size=8, warmup_steps=1
    )
    train(train_cfg, model_cfg, root / "run", progress=False)
    return root / "run"


def rss_mb(pid: int) -> float:
    """Resident memory of a process in MiB (Linux)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def start_server(run: Path, threads: int | None) -> tuple[subprocess.Popen, str]:
    cmd = [sys.executable, "-m", "tempovla.serve.cli", "--run", str(run), "--port", "0", "--quiet"]
    if threads:
        cmd += ["--threads", str(threads)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if "listening on" not in line:
        proc.kill()
        raise RuntimeError(f"server did not start: {line!r}")
    return proc, line.split("listening on ")[1].split()[0]


def closed_loop(url: str, n: int, meta: dict, seed: int, start: Any, results: Any) -> None:
    """One client process: ``n`` back-to-back requests; puts (round-trip ms list, batch-1 infer ms list)."""
    rng = np.random.default_rng(seed)
    speeds = meta["training_speeds"]
    lat, infer = [], []
    with PolicyClient(url, timeout=60) as c:
        start.wait()
        for _ in range(n):
            obs = {"state": rng.standard_normal(meta["state_dim"]).astype(np.float32) * 0.1}
            t0 = time.perf_counter()
            answer = c.infer_full(obs, "lift the red block", float(rng.choice(speeds)))
            lat.append((time.perf_counter() - t0) * 1000)
            if answer["timing"]["batch"] == 1:
                infer.append(answer["timing"]["infer_ms"])
    results.put((lat, infer))


def latency(url: str, meta: dict, clients: int, n: int) -> dict[str, Any]:
    ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: the client process never imports torch
    barrier, results = ctx.Barrier(clients + 1), ctx.Queue()
    procs = [ctx.Process(target=closed_loop, args=(url, n, meta, i, barrier, results)) for i in range(clients)]
    for p in procs:
        p.start()
    barrier.wait()  # every client connected: start the clock with all of them
    t0 = time.perf_counter()
    parts = [results.get(timeout=600) for _ in procs]
    wall = time.perf_counter() - t0
    for p in procs:
        p.join(30)
    lat = [x for part, _ in parts for x in part]
    infer = [x for _, part in parts for x in part]
    a = np.asarray(lat)
    return {
        "clients": clients,
        "requests": int(a.size),
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
        "throughput_rps": a.size / wall,
        "compute_ms_batch1_median": float(np.median(infer)) if infer else None,
    }


def soak(url: str, meta: dict, pid: int, duration: float, clients: int) -> dict[str, Any]:
    stop = threading.Event()
    counts = {"requests": 0, "errors_answered": 0, "reconnects": 0, "failures": 0}
    lock = threading.Lock()

    def worker(seed: int) -> None:
        rng = np.random.default_rng(1000 + seed)
        while not stop.is_set():
            try:
                with PolicyClient(url, timeout=60) as c:
                    for _ in range(50):
                        if stop.is_set():
                            return
                        obs = {"state": rng.standard_normal(meta["state_dim"]).astype(np.float32) * 0.1}
                        c.infer(obs, "lift the red block", float(rng.uniform(*meta.get("speed_range") or (0.5, 1.5))))
                        with lock:
                            counts["requests"] += 1
                    c._ws.send(b"\xc1 not msgpack")  # a malformed frame: answered with an error, connection kept
                    if unpack(c._ws.recv(timeout=60))["type"] == "error":
                        with lock:
                            counts["errors_answered"] += 1
                with lock:
                    counts["reconnects"] += 1
            except Exception as exc:  # noqa: BLE001 - a soak counts failures instead of stopping at the first
                with lock:
                    counts["failures"] += 1
                print(f"soak client {seed}: {exc.__class__.__name__}: {exc}", file=sys.stderr)

    threads = [threading.Thread(target=worker, args=(i,), daemon=True) for i in range(clients)]
    samples: list[tuple[float, float]] = []
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    while (now := time.perf_counter() - t0) < duration:
        samples.append((now, rss_mb(pid)))
        time.sleep(1.0)
    stop.set()
    for t in threads:
        t.join(60)
    samples.append((time.perf_counter() - t0, rss_mb(pid)))
    warm = next(rss for t, rss in samples if t >= duration / 10)
    final = samples[-1][1]
    return {
        "duration_s": duration,
        "clients": clients,
        **counts,
        "rss_start_mb": samples[0][1],
        "rss_after_warmup_mb": warm,
        "rss_final_mb": final,
        "rss_max_mb": max(r for _, r in samples),
        "growth_pct": 100 * (final - warm) / warm,
        "rss_samples": [[round(t, 1), round(r, 1)] for t, r in samples],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", help="run directory to serve (default: train a tiny one in a temp dir)")
    p.add_argument(
        "--conditioning",
        default="soft_prompt",
        help="speed conditioning of the self-trained tiny run (soft_prompt, text, modulation); with text every soak "
        "request is a new prompt, the worst case for the server's prompt cache",
    )
    p.add_argument("--requests", type=int, default=200, help="requests per client in the latency phases")
    p.add_argument("--duration", type=float, default=60.0, help="soak seconds (default 60; the full soak is 600)")
    p.add_argument("--soak-clients", type=int, default=4)
    p.add_argument("--threads", type=int, default=None, help="server torch threads")
    p.add_argument("--out", help="write the results as JSON here")
    args = p.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        run = Path(args.run) if args.run else tiny_run(Path(tmp), args.conditioning)
        proc, url = start_server(run, args.threads)
        try:
            meta = PolicyClient(url).connect()
            latency(url, meta, 1, 20)  # warm-up: first prompts, allocator
            one = latency(url, meta, 1, args.requests)
            four = latency(url, meta, 4, args.requests)
            compute = one["compute_ms_batch1_median"]
            bound = 2 * one["p99_ms"] + 3 * compute
            for name, r in (("1 client ", one), ("4 clients", four)):
                print(f"{name}: p50 {r['p50_ms']:.2f} ms  p99 {r['p99_ms']:.2f} ms  ({r['throughput_rps']:.0f} req/s)")
            print(
                f"target   : p99(4) <= 2 x p99(1) + 3 x compute = 2 x {one['p99_ms']:.2f} + 3 x {compute:.2f} = "
                f"{bound:.2f} ms -> {'PASS' if four['p99_ms'] <= bound else 'FAIL'}"
            )
            s = soak(url, meta, proc.pid, args.duration, args.soak_clients)
            print(
                f"soak {s['duration_s']:.0f} s, {s['clients']} clients: {s['requests']} requests, "
                f"{s['errors_answered']} malformed frames answered, {s['reconnects']} reconnects, "
                f"{s['failures']} failures; RSS {s['rss_after_warmup_mb']:.1f} -> {s['rss_final_mb']:.1f} MiB "
                f"({s['growth_pct']:+.2f}%, max {s['rss_max_mb']:.1f}) -> {'PASS' if s['growth_pct'] <= 5 else 'FAIL'}"
            )
        finally:
            proc.terminate()
            proc.wait(20)
    result = {
        "command": " ".join(["python", "benchmarks/bench_serve.py", *(argv if argv is not None else sys.argv[1:])]),
        "cpu_count": os.cpu_count(),
        "loadavg_at_end": os.getloadavg(),  # this machine is shared: other work inflates the tails
        "latency_1": one,
        "latency_4": four,
        "target_p99_4_ms": bound,
        "latency_pass": four["p99_ms"] <= bound,
        "soak": s,
        "soak_pass": s["growth_pct"] <= 5 and s["failures"] == 0,
    }
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    return 0 if result["latency_pass"] and result["soak_pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
