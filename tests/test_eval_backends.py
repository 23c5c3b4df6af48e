"""The process backend's own pool: a job that fails in a worker raises its own exception in the caller, and the
workers are gone afterwards (no hang, nothing left running)."""

import multiprocessing as mp

import pytest

pytest.importorskip("torch", reason="needs the policy extra: pip install -e '.[policy]'")

from tempovla.eval.backends import run_process


def test_a_failing_job_raises_its_error_in_the_caller(tmp_path):
    job = {"run": str(tmp_path / "no_run"), "num_inference_steps": 1, "out_of_range": None, "episodes": [0, 1]}
    got = []
    with pytest.raises(ValueError, match=r"no_run/config\.json: not found"):
        run_process([job], 2, got.extend)
    assert got == [] and mp.active_children() == []
