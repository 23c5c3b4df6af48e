"""The process backend's own pool: a job that fails in a worker raises its own exception in the caller, and the
workers are gone afterwards (no hang, nothing left running); the typed job splits and travels as it is."""

import multiprocessing as mp
import pickle

import pytest

pytest.importorskip("torch", reason="needs the policy extra: pip install -e '.[policy]'")

from tempovla.eval.backends import chunked_jobs, run_process, single_episode_jobs
from tempovla.eval.jobs import EpisodeJob


def _job(run: str, episodes=(0, 1)) -> EpisodeJob:
    return EpisodeJob(
        policy="tempo", run=run, suite="libero_object", task=3, condition="fixed:1", episodes=episodes, budget=384,
        seed=0, execute_steps=5, settle_steps=10, num_inference_steps=1,
    )  # fmt: skip


def test_a_job_splits_into_episodes_and_chunks_and_pickles():
    job = _job("runs/a", episodes=range(7))
    assert job.episodes == (0, 1, 2, 3, 4, 5, 6) and job.run_label == "runs/a"  # the records name the run as given
    assert [j.episodes for j in single_episode_jobs([job])] == [(e,) for e in range(7)]
    chunks = chunked_jobs([job], 3)
    assert [c.episodes for c in chunks] == [(0, 1, 2), (3, 4, 5), (6,)]
    assert all(c.budget == 384 and c.task == 3 and c.condition == "fixed:1" for c in chunks)
    assert pickle.loads(pickle.dumps(job)) == job  # it crosses a process or a Ray node as it is


def test_a_failing_job_raises_its_error_in_the_caller(tmp_path):
    job = _job(str(tmp_path / "no_run"))
    got = []
    with pytest.raises(ValueError, match=r"no_run/config\.json: not found"):
        run_process([job], 2, got.extend)
    assert got == [] and mp.active_children() == []
