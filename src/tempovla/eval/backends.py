"""Where evaluation episodes run: worker processes on this machine, or actors on a Ray cluster.

A *job* is a plain dict naming one (policy, condition, task) and a list of initial-state indices (``episodes``); an
:class:`EpisodeWorker` runs it and returns one record per episode. Every backend runs jobs through one, so an
episode's record does not depend on where it ran: the simulator resets deterministically, and the policy's noise is
seeded per episode (:func:`~tempovla.eval.jobs.episode_seed`).

Each worker owns what it keeps between jobs (its loaded policies, one simulator, the tasks' fixed states) as an
:class:`EpisodeWorker` object; no module holds state:

* ``process`` (default): ``workers`` spawned processes, each making its own :class:`EpisodeWorker` in
  :func:`_process_worker` and taking jobs from a shared queue (with ``workers == 1``, the caller makes one and runs
  the jobs itself). Jobs are single episodes, queued in (task, policy, condition) order so that a worker keeps its
  simulator and policy between them, and each record comes back as soon as its episode ends.
* ``ray`` (extra ``[ray]``): one Ray actor per CPU of the cluster (a local one of ``workers`` CPUs, or an existing one
  at ``address``), each holding an :class:`EpisodeWorker`, fed one (policy, condition, task, chunk of initial states)
  at a time. A run's config and latest checkpoint travel through Ray's object store as one archive, unpacked once per
  content on each node, so no shared filesystem is needed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import multiprocessing as mp
import os
import pickle
import queue
import tarfile
import tempfile
import traceback
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tempovla.common import atomic_path
from tempovla.eval.config import BACKENDS  # noqa: F401 - the backends here, named once in the config
from tempovla.eval.jobs import EpisodeJob, episode_seed
from tempovla.policy.adapter import ServedChunkPolicy, TorchChunkPolicy, is_served

RAY_INSTALL_HINT = "the ray backend needs Ray: pip install -e '.[ray]'"


class EpisodeWorker:
    """Runs jobs, keeping between them what is slow to make: loaded policies, one simulator, the tasks' fixed states.

    Made once per worker (pool process, Ray actor, or the caller running the episodes itself), with one torch
    thread: the workers share the machine's cores, and the caller running a 1-worker sweep computes exactly as a pool
    worker does.
    """

    def __init__(self) -> None:
        import torch

        torch.set_num_threads(1)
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

    def simulator(
        self,
        suite: str,
        task: int,
        images: bool,
        controller: str,
        camera_size: int | None = None,
        obs_names: str = "tempovla",
    ) -> Any:
        from tempovla.sim.controller import make_controlled_env

        key = (suite, task, images, controller, camera_size, obs_names)
        if key != self.env_key:
            self.close_env()
            size = {"camera_size": camera_size} if camera_size else {}
            self.env = make_controlled_env(suite, task, controller, images=images, obs_names=obs_names, **size)
            self.env_key = key
        return self.env

    def init_states(self, suite: str, task: int) -> np.ndarray:
        from tempovla.sim.env import init_states

        if (suite, task) not in self.states:  # building LIBERO's benchmark object is slow and chatty: once per task
            self.states[(suite, task)] = init_states(suite, task)
        return self.states[(suite, task)]

    def run(self, job: EpisodeJob) -> list[dict]:
        """Run the episodes of one job; one record per episode (the rollout's, plus where it ran)."""
        from tempovla.control.rollout import RolloutConfig, rollout
        from tempovla.control.schedulers import make_scheduler

        policy = self.policy(job.run, job.num_inference_steps, job.out_of_range)
        env = self.simulator(job.suite, job.task, job.images, job.controller, job.camera_size, job.obs_names)
        states = self.init_states(job.suite, job.task)
        scheduler = make_scheduler(job.condition, object_keys=list(job.object_keys), **job.vlm_options)
        cfg = RolloutConfig(
            execute_steps=job.execute_steps,
            max_steps=job.budget,
            scale_budget=False,  # the job carries its budget, decided once by the evaluator's rule
            settle_steps=job.settle_steps,
            trace=job.trace,
            trace_objects=job.object_keys,
        )
        out = []
        try:
            for ep in job.episodes:
                noise_seed = episode_seed(job.seed, job.task, ep)
                policy.reseed(noise_seed)
                index = ep % len(states)
                rec = rollout(env, policy, states[index], scheduler=scheduler, config=cfg)
                rec.update(
                    {
                        "policy": job.policy,
                        "run": job.run_label,
                        "condition": job.condition,
                        "suite": job.suite,
                        "task": job.task,
                        "episode": ep,
                        "init_state_index": index,
                        "seed": job.seed,
                        "noise_seed": noise_seed,
                        "controller": job.controller,
                        "obs_names": job.obs_names,
                    }
                )
                out.append(rec)
        finally:
            if hasattr(scheduler, "close"):
                scheduler.close()
        return out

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


# ------------------------------------------------------------------------------------------------- process backend
def single_episode_jobs(jobs: Iterable[EpisodeJob]) -> list[EpisodeJob]:
    """One job per episode, so every record reaches the caller (and the resume log) when its episode ends."""
    return [job.with_episodes([ep]) for job in jobs for ep in job.episodes]


def _process_worker(jobs: Any, results: Any) -> None:
    """A pool process: its own :class:`EpisodeWorker`, jobs from ``jobs`` until a None, ``(ok, payload)`` answers."""
    worker = EpisodeWorker()
    try:
        for job in iter(jobs.get, None):
            try:
                results.put((True, worker.run(job)))
            except Exception as exc:  # noqa: BLE001 - sent to the caller, which raises it there
                try:
                    pickle.dumps(exc)
                except Exception:  # noqa: BLE001 - an exception that cannot travel goes as its traceback
                    exc = RuntimeError(f"an evaluation worker failed:\n{traceback.format_exc()}")
                results.put((False, exc))
    finally:
        worker.close()


def _next_answer(results: Any, procs: Sequence[Any]) -> tuple[bool, Any]:
    """The next answer of the pool; a worker that died without one (killed, a crash in native code) raises."""
    while True:
        try:
            return results.get(timeout=1.0)
        except queue.Empty:
            dead = [p for p in procs if p.exitcode not in (None, 0)]
            if dead:
                raise RuntimeError(f"an evaluation worker died (exit code {dead[0].exitcode})") from None


def run_process(jobs: Sequence[EpisodeJob], workers: int, on_records: Callable[[list[dict]], None]) -> None:
    """Run ``jobs`` in ``workers`` processes (in this one when ``workers == 1``), calling ``on_records`` as they end;
    the first job that fails raises its exception here."""
    jobs = single_episode_jobs(jobs)
    if workers == 1:
        worker = EpisodeWorker()
        try:
            for job in jobs:
                on_records(worker.run(job))
        finally:
            worker.close()
        return
    ctx = mp.get_context("spawn")
    todo, results = ctx.Queue(), ctx.Queue()
    procs = [ctx.Process(target=_process_worker, args=(todo, results), daemon=True) for _ in range(workers)]
    for p in procs:
        p.start()
    for job in jobs:
        todo.put(job)
    for _ in procs:
        todo.put(None)
    finished = False
    try:
        for _ in jobs:
            ok, payload = _next_answer(results, procs)
            if not ok:
                raise payload
            on_records(payload)
        finished = True
    finally:
        for p in procs:
            if finished:
                p.join(timeout=60)  # each has its None: it closes its simulator and exits
            if p.is_alive():
                p.terminate()
                p.join()
        todo.cancel_join_thread()  # jobs never taken (after a failure) must not hold up this process's exit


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
    try:
        with atomic_path(final) as tmp, tarfile.open(fileobj=io.BytesIO(blob), mode="r") as tar:
            tmp.mkdir()
            tar.extractall(tmp, filter="data")
    except OSError:
        if not (final / "config.json").is_file():
            raise
        # another worker won the race to move its copy into place (its copy is identical); ours is removed
    return str(final)


def chunked_jobs(jobs: Iterable[EpisodeJob], chunk: int) -> list[EpisodeJob]:
    """Split each job's episodes into chunks of at most ``chunk`` (one Ray task each)."""
    out = []
    for job in jobs:
        eps = job.episodes
        out += [job.with_episodes(eps[i : i + chunk]) for i in range(0, len(eps), chunk)]
    return out


class _RayWorker:
    """A Ray actor's state: one :class:`EpisodeWorker` for the actor's life, runs unpacked on this node."""

    def __init__(self) -> None:
        self.worker = EpisodeWorker()

    def run(self, job: EpisodeJob, blob: bytes) -> list[dict]:
        return self.worker.run(dataclasses.replace(job, run=unpack_run(blob)))


def run_ray(
    jobs: Sequence[EpisodeJob],
    workers: int,
    on_records: Callable[[list[dict]], None],
    *,
    address: str | None = None,
    chunk: int = 5,
) -> None:
    """Run ``jobs`` on Ray actors, one per CPU of the cluster at ``address``, else of a local one of ``workers``
    CPUs (a Ray already initialised in this process is used as it is and left running)."""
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
    actors: list[Any] = []
    try:
        chunks = chunked_jobs(jobs, chunk)
        blobs = {run: ray.put(pack_run(run)) for run in dict.fromkeys(job.run for job in chunks)}
        # a dead actor is restarted and its job retried, up to twice (what a task's max_retries=2 was)
        actor_class = ray.remote(num_cpus=1, max_restarts=2, max_task_retries=2)(_RayWorker)
        cpus = max(1, int(ray.cluster_resources().get("CPU", workers)))
        actors = [actor_class.remote() for _ in range(min(cpus, len(chunks)))]
        todo = iter(chunks)
        pending: dict[Any, Any] = {}

        def feed(actor: Any) -> None:
            job = next(todo, None)
            if job is not None:
                pending[actor.run.remote(job, blobs[job.run])] = actor

        for actor in actors:
            feed(actor)
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            actor = pending.pop(done[0])
            on_records(ray.get(done[0]))
            feed(actor)
    finally:
        for actor in actors:  # its simulator goes with its process
            ray.kill(actor)
        if started:
            ray.shutdown()
