"""DistributedDataParallel: 2 processes on gloo (CPU) compute the same gradients as 1 process on the same global batch.

Runs the real entry point under torchrun; the global batch of a step depends only on the step (StepBatchSampler), so
both runs see the same samples, split in two halves in the DDP run.
"""

import os
import subprocess
import sys

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("safetensors")
pytest.importorskip("transformers")

from safetensors.torch import load_file  # noqa: E402

from tempovla.data.episodes import write_episodes  # noqa: E402
from tempovla.policy.synthetic import reach_episodes  # noqa: E402

# Three processes start torch and MiniLM (about 30 s on 2 cores): kept out of the fast suite.
pytestmark = [pytest.mark.policy, pytest.mark.slow]


def test_two_gloo_processes_match_one_process(tmp_path):
    data = tmp_path / "reach.hdf5"
    write_episodes(data, reach_episodes(6, seed=4), compression=None)
    common = [
        "-m",
        "tempovla.policy.train",
        "--data",
        str(data),
        "--preset",
        "tiny",
        "--steps",
        "1",
        "--batch-size",
        "8",
        "--conditioning",
        "soft_prompt",
        "--no-progress",
        "--d-model",
        "32",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "GLOO_SOCKET_IFNAME": "lo"}
    single = subprocess.run(
        [sys.executable, *common, "--out", str(tmp_path / "one"), "--dump-grads", str(tmp_path / "one.safetensors")],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert single.returncode == 0, single.stderr[-2000:]
    ddp = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node",
            "2",
            *common,
            "--out",
            str(tmp_path / "two"),
            "--dump-grads",
            str(tmp_path / "two.safetensors"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert ddp.returncode == 0, ddp.stderr[-3000:]
    g1, g2 = load_file(tmp_path / "one.safetensors"), load_file(tmp_path / "two.safetensors")
    assert g1.keys() == g2.keys() and len(g1) > 10
    for name in g1:
        assert torch.allclose(g1[name], g2[name], rtol=1e-4, atol=1e-6), name
    assert any(g1[n].abs().sum() > 0 for n in g1 if n.startswith("soft_prompt"))
    # (The weights after the step are not compared: Adam's first step is lr * sign(g), and gradients that are zero in
    # exact arithmetic, such as the key biases of attention, flip sign with the summation order.)
