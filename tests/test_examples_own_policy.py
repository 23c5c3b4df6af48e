"""examples/own_policy_server.py: a model of one's own behind tempovla's server, served and evaluated for real."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "own_policy_server.py"
pytest.importorskip("websockets")
pytest.importorskip("torch")  # the example serves a torch model


@pytest.fixture(scope="module")
def served():
    proc = subprocess.Popen(
        [sys.executable, str(EXAMPLE), "--port", "0", "--object", "alphabet_soup_1"], stdout=subprocess.PIPE, text=True
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("listening on ws://"), line
        yield line.split()[-1]
    finally:
        proc.terminate()
        assert proc.wait(20) == 0


def test_the_example_serves_with_its_state_keys_and_the_speed_rule(served):
    from tempovla_client import PolicyClient, RemoteError

    obs = {
        "robot0_eef_pos": np.zeros(3),
        "alphabet_soup_1_to_eef_pos": np.array([0.1, 0.0, -0.2]),
        "state": np.ones(50),
    }
    with PolicyClient(served, timeout=30) as c:
        assert c.metadata["state_keys"] == [["robot0_eef_pos", 3], ["alphabet_soup_1_to_eef_pos", 3]]
        chunk = c.infer(obs, "pick up the alphabet soup", 1.25)
        assert chunk.shape == (10, 7) and chunk[0, 0] > 0 and chunk[0, 2] < 0  # towards the object, above it
        with pytest.raises(RemoteError, match=r"bad_request.*'speed'.*2.*\[0.5, 1.5\]"):
            c.infer(obs, "pick up the alphabet soup", 2.0)


def test_the_stand_in_model_moves_in_proportion_to_the_commanded_speed(served):
    from tempovla_client import PolicyClient

    # the object 1 m away: no step is cut short
    far = {"robot0_eef_pos": np.array([0.0, 0.0, 0.3]), "alphabet_soup_1_to_eef_pos": np.array([1.0, -1.0, 0.9])}
    with PolicyClient(served, timeout=30) as c:
        at = {s: c.infer(far, "pick up the alphabet soup", s) for s in (0.5, 1.0, 1.5)}
    assert at[1.0].shape == (10, 7)
    np.testing.assert_allclose(at[1.5][:, :3], 1.5 * at[1.0][:, :3], rtol=1e-6, atol=0)
    np.testing.assert_allclose(at[0.5][:, :3], 0.5 * at[1.0][:, :3], rtol=1e-6, atol=0)
    assert np.all(at[1.0][:, 6] == -1)


@pytest.mark.slow
def test_the_example_is_evaluated_by_tempovla_eval_in_libero(served, tmp_path):
    pytest.importorskip("libero")
    out = tmp_path / "mine.json"
    cmd = [str(Path(sys.executable).parent / "tempovla"), "eval", "--policy", f"mine={served}", "--suite"]
    cmd += ["libero_object", "--tasks", "0", "--episodes-per-task", "1", "--speeds", "1,1.5", "--max-steps", "20"]
    res = subprocess.run([*cmd, "--json", str(out)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    rows = {r["condition"]: r for r in json.loads(out.read_text())["per_episode"]}
    assert set(rows) == {"fixed:1", "fixed:1.5"} and all(r["error"] is None for r in rows.values())
    log = [json.loads(line) for line in out.with_suffix(".episodes.jsonl").read_text().splitlines()[1:]]
    paths = {r["condition"]: np.asarray(r["path"]) for r in log}
    moved = {c: np.linalg.norm(p[10] - p[0]) for c, p in paths.items()}  # the first 10 steps: far from the target
    assert moved["fixed:1.5"] > 1.2 * moved["fixed:1"]
