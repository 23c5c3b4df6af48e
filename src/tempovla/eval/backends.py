"""Where evaluation episodes run: worker processes on this machine, or tasks on a Ray cluster.

A *job* is a plain dict naming one (policy, condition, task) and a list of initial-state indices (``episodes``);
:func:`run_job` runs it in the calling process and returns one record per episode. Both backends call it, so an
episode's record does not depend on where it ran: the simulator resets deterministically, and the policy's noise is
seeded per episode (:func:`episode_seed`).

* ``process`` (default): a spawn pool of ``workers`` processes, one torch thread each. Jobs are single episodes,
  handed out in (task, policy, condition) order so that a worker keeps its simulator and policy between them, and
  each record comes back as soon as its episode ends.
* ``ray`` (extra ``[ray]``): one Ray task per (policy, condition, task, chunk of initial states), on a local cluster
  of ``workers`` CPUs or an existing one (``address``). A run's config and latest checkpoint travel through Ray's
  object store as one archive, unpacked once per worker process, so no shared filesystem is needed.
"""

from __future__ import annotations

import hashlib
import io
import multiprocessing as mp
import os
import tarfile
import tempfile
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

BACKENDS = ("process", "ray")
RAY_INSTALL_HINT = "the ray backend needs Ray: pip install -e '.[ray]'"
#: The environment variable a served policy's bearer token is read from (never from the command line).
TOKEN_ENV = "TEMPOVLA_TOKEN"


def is_served(run: str | os.PathLike) -> bool:
    """Whether a policy spec names a policy served by ``tempovla serve`` (``ws://HOST:PORT``) rather than a run."""
    return str(run).startswith(("ws://", "wss://"))


def _client(url: str, **kwargs: Any) -> Any:
    try:
        from tempovla_client import PolicyClient
    except ImportError as exc:  # websockets / msgpack missing
        raise ImportError("a served policy needs the serve extra: pip install -e '.[serve]'") from exc
    return PolicyClient(url, token=os.environ.get(TOKEN_ENV) or None, **kwargs)


def served_metadata(url: str) -> dict[str, Any]:
    """The model metadata a served policy reports on connect (what its health endpoint gives)."""
    try:
        with _client(url, timeout=30, retry_for=5) as client:
            return dict(client.metadata)
    except (ConnectionError, TimeoutError, OSError) as exc:
        raise ValueError(f"cannot reach the served policy at {url}: {exc}") from None


def episode_seed(seed: int, task: int, episode: int) -> int:
    """The policy's noise seed of one episode (tuples of ints hash the same in every process and run)."""
    return hash((seed, task, episode)) % (2**31)


class TorchChunkPolicy:
    """Adapts a trained :class:`~tempovla.policy.model.TempoPolicy` to the rollout's chunk-policy call."""

    def __init__(
        self, model: Any, *, num_inference_steps: int = 10, seed: int = 0, out_of_range: str | None = None
    ) -> None:
        import torch

        self.model = model
        self.out_of_range = out_of_range  # None: the run's own rule (tempovla.policy.config.resolve_speed)
        self.num_steps = num_inference_steps
        self.generator = torch.Generator().manual_seed(seed)
        self.image_keys = tuple(model.config.image_keys)

    def reseed(self, seed: int) -> None:
        self.generator.manual_seed(seed)

    def __call__(self, obs, instruction: str, speed: float) -> np.ndarray:
        import torch

        c = self.model.config
        noise = torch.randn(1, c.horizon, c.action_dim, generator=self.generator)
        batch = {"state": obs["state"], "instruction": instruction}
        for key in self.image_keys:
            batch[f"images/{key}"] = obs[key]
        return self.model.sample_actions(
            batch, speed=speed, num_steps=self.num_steps, noise=noise, out_of_range=self.out_of_range
        )[0].numpy()


class ServedChunkPolicy:
    """A policy served by ``tempovla serve`` as the rollout's chunk policy, with the same noise as a local run.

    :meth:`reseed` sends the episode's seed with every request and counts the chunks (``draw``): the server's noise for
    chunk k is then the k-th draw of a generator seeded once per episode, exactly :class:`TorchChunkPolicy`'s, so a
    served run gives the same episodes as the same run evaluated locally (docs/serve.md, ``draw``).

    Args:
        url: ``ws://HOST:PORT`` of the server (a bearer token is read from ``$TEMPOVLA_TOKEN``).
        num_inference_steps: Euler steps asked of the server.
        out_of_range: clamp the speed to the served ``speed_range`` before sending (a single-speed baseline run at
            other speeds); None leaves the speed to the server's own rule.
    """

    def __init__(
        self, url: str, *, num_inference_steps: int = 10, seed: int = 0, out_of_range: str | None = None
    ) -> None:
        self.client = _client(url, timeout=120, retry_for=30)
        self.metadata = self.client.connect()
        self.image_keys = tuple(self.metadata.get("image_keys", ()))
        self.num_steps = num_inference_steps
        self.out_of_range = out_of_range
        self.reseed(seed)

    def reseed(self, seed: int) -> None:
        self.seed, self.draw = int(seed), 0

    def __call__(self, obs, instruction: str, speed: float) -> np.ndarray:
        if self.out_of_range is not None:
            from tempovla.policy.config import resolve_speed

            speed = resolve_speed(speed, self.metadata["speed_range"], self.out_of_range)
        chunk = self.client.infer(obs, instruction, speed, seed=self.seed, draw=self.draw, num_steps=self.num_steps)
        self.draw += 1
        return chunk

    def close(self) -> None:
        self.client.close()


class WorkerCache:
    """What one worker process keeps between jobs: loaded policies, one simulator, the tasks' fixed states."""

    def __init__(self) -> None:
        self.policies: dict[tuple, TorchChunkPolicy | ServedChunkPolicy] = {}
        self.env_key: tuple | None = None
        self.env: Any = None
        self.states: dict[tuple[str, int], np.ndarray] = {}

    def policy(
        self, run: str, num_inference_steps: int, out_of_range: str | None = None
    ) -> TorchChunkPolicy | ServedChunkPolicy:
        from tempovla.policy.train import load_policy

        key = (run, num_inference_steps, out_of_range)
        if key not in self.policies and is_served(run):
            self.policies[key] = ServedChunkPolicy(
                run, num_inference_steps=num_inference_steps, out_of_range=out_of_range
            )
        elif key not in self.policies:
            self.policies[key] = TorchChunkPolicy(
                load_policy(run), num_inference_steps=num_inference_steps, out_of_range=out_of_range
            )
        return self.policies[key]

    def simulator(self, suite: str, task: int, images: bool, controller: str, camera_size: int | None = None) -> Any:
        from tempovla.sim.controller import make_controlled_env

        key = (suite, task, images, controller, camera_size)
        if key != self.env_key:
            self.close_env()
            size = {"camera_size": camera_size} if camera_size else {}
            self.env = make_controlled_env(suite, task, controller, images=images, **size)
            self.env_key = key
        return self.env

    def init_states(self, suite: str, task: int) -> np.ndarray:
        from tempovla.sim.env import init_states

        if (suite, task) not in self.states:  # building LIBERO's benchmark object is slow and chatty: once per task
            self.states[(suite, task)] = init_states(suite, task)
        return self.states[(suite, task)]

    def close_env(self) -> None:
        if self.env is not None:
            self.env.close()
        self.env, self.env_key = None, None

    def close(self) -> None:
        self.close_env()
        for policy in self.policies.values():
            if isinstance(policy, ServedChunkPolicy):
                policy.close()
        self.policies = {k: p for k, p in self.policies.items() if not isinstance(p, ServedChunkPolicy)}


def run_job(job: dict, cache: WorkerCache) -> list[dict]:
    """Run the episodes of one job in this process; one record per episode (the rollout's, plus where it ran)."""
    from tempovla.control.rollout import RolloutConfig, rollout
    from tempovla.control.schedulers import make_scheduler

    policy = cache.policy(job["run"], job["num_inference_steps"], job.get("out_of_range"))
    env = cache.simulator(job["suite"], job["task"], job["images"], job["controller"], job.get("camera_size"))
    states = cache.init_states(job["suite"], job["task"])
    scheduler = make_scheduler(job["condition"], object_keys=job["object_keys"], **job["vlm_options"])
    cfg = RolloutConfig(
        execute_steps=job["execute_steps"],
        max_steps=job["budget"],
        scale_budget=False,  # the job carries its budget, decided once by the evaluator's rule
        settle_steps=job["settle_steps"],
    )
    out = []
    try:
        for ep in job["episodes"]:
            noise_seed = episode_seed(job["seed"], job["task"], ep)
            policy.reseed(noise_seed)
            index = ep % len(states)
            rec = rollout(env, policy, states[index], scheduler=scheduler, config=cfg)
            rec.update(
                {
                    "policy": job["policy"],
                    "run": job["run_label"],
                    "condition": job["condition"],
                    "suite": job["suite"],
                    "task": job["task"],
                    "episode": ep,
                    "init_state_index": index,
                    "seed": job["seed"],
                    "noise_seed": noise_seed,
                    "controller": job["controller"],
                }
            )
            out.append(rec)
    finally:
        if hasattr(scheduler, "close"):
            scheduler.close()
    return out


# ------------------------------------------------------------------------------------------------- process backend
_CACHE: WorkerCache | None = None  # one per worker process (pool or Ray), made by process_cache()


def process_cache(*, fresh: bool = False) -> WorkerCache:
    """This worker process's cache, made on first use (or anew with ``fresh``) with one torch thread: every worker of
    both backends, and the caller itself when it runs the episodes (a fresh cache per call there, so a run retrained
    between two calls is loaded again)."""
    global _CACHE
    if _CACHE is None or fresh:
        import torch

        torch.set_num_threads(1)
        _CACHE = WorkerCache()
    return _CACHE


def _pool_run(job: dict) -> list[dict]:
    return run_job(job, process_cache())


def single_episode_jobs(jobs: Iterable[dict]) -> list[dict]:
    """One job per episode, so every record reaches the caller (and the resume log) when its episode ends."""
    return [{**job, "episodes": [ep]} for job in jobs for ep in job["episodes"]]


def run_process(jobs: Sequence[dict], workers: int, on_records: Callable[[list[dict]], None]) -> None:
    """Run ``jobs`` in ``workers`` processes (in this one when ``workers == 1``), calling ``on_records`` as they end."""
    jobs = single_episode_jobs(jobs)
    if workers == 1:
        cache = process_cache(fresh=True)
        try:
            for job in jobs:
                on_records(run_job(job, cache))
        finally:
            cache.close()
        return
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=process_cache) as pool:
        for recs in pool.imap_unordered(_pool_run, jobs):
            on_records(recs)


# ----------------------------------------------------------------------------------------------------- ray backend
def pack_run(run: str | os.PathLike) -> bytes:
    """A run's ``config.json`` and latest checkpoint (weights and meta, not the optimizer) as a tar archive."""
    from tempovla.policy.train import checkpoints

    run = Path(run)
    ckpts = checkpoints(run)
    if not ckpts:
        raise ValueError(f"{run}: no checkpoint to send to the Ray workers")
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        tar.add(run / "config.json", arcname="config.json")
        for name in ("model.safetensors", "meta.json"):
            path = ckpts[-1] / name
            if path.is_file():
                tar.add(path, arcname=f"checkpoints/{ckpts[-1].name}/{name}")
    return buf.getvalue()


def unpack_run(blob: bytes, root: str | os.PathLike | None = None) -> str:
    """Unpack a :func:`pack_run` archive once per content (keyed by its hash) and return the run folder."""
    digest = hashlib.sha256(blob).hexdigest()[:16]
    base = Path(root) if root else Path(tempfile.gettempdir()) / "tempovla_ray_runs"
    final = base / digest
    if (final / "config.json").is_file():
        return str(final)
    base.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{digest}.", dir=base))
    with tarfile.open(fileobj=io.BytesIO(blob), mode="r") as tar:
        tar.extractall(tmp, filter="data")
    try:
        os.replace(tmp, final)  # another worker may have won the race: its copy is identical
    except OSError:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
    return str(final)


def chunked_jobs(jobs: Iterable[dict], chunk: int) -> list[dict]:
    """Split each job's episodes into chunks of at most ``chunk`` (one Ray task each)."""
    out = []
    for job in jobs:
        eps = list(job["episodes"])
        out += [{**job, "episodes": eps[i : i + chunk]} for i in range(0, len(eps), chunk)]
    return out


def run_ray(
    jobs: Sequence[dict],
    workers: int,
    on_records: Callable[[list[dict]], None],
    *,
    address: str | None = None,
    chunk: int = 5,
) -> None:
    """Run ``jobs`` as Ray tasks: on the cluster at ``address``, else on a local one of ``workers`` CPUs."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError(RAY_INSTALL_HINT) from exc
    started = not ray.is_initialized()
    if started:
        env = {"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}}
        if address:
            ray.init(address=address, runtime_env=env, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, runtime_env=env, log_to_driver=False)
    try:
        blobs = {run: ray.put(pack_run(run)) for run in dict.fromkeys(job["run"] for job in jobs)}
        remote = ray.remote(num_cpus=1, max_retries=2)(_ray_run)
        pending = [remote.remote(job, blobs[job["run"]]) for job in chunked_jobs(jobs, chunk)]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            on_records(ray.get(done[0]))
    finally:
        if started:
            ray.shutdown()


def _ray_run(job: dict, blob: bytes) -> list[dict]:
    return run_job({**job, "run": unpack_run(blob)}, process_cache())  # a Ray worker process runs many tasks
