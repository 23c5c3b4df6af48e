"""End to end across the two Python environments: a LeRobot-plugin checkpoint served from the plugin's 3.12 venv
(``tempovla serve --lerobot``), evaluated from this venv by ``tempovla eval --policy`` in the real LIBERO simulator.

The checkpoint is the plugin's tiny random ``smolvla_tempo`` (text prefix) in LeRobot's LIBERO features (two cameras,
8-dim state): success is not expected. Checked: every (speed, episode) row exists with the commanded speed on every
chunk; the served chunks depend on the speed (same episode, same noise, same initial state: the end-effector paths at
0.5x and 1.5x part within the first chunk); the round-trip latency of a chunk is measured; the server answered every
chunk without an error. Needs the plugin's interpreter: ``$TEMPOVLA_LEROBOT_PYTHON`` or
``integrations/lerobot/.venv/bin/python`` (``.ci/run`` builds it).
"""

import json
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
PLUGIN_PYTHON = Path(os.environ.get("TEMPOVLA_LEROBOT_PYTHON", ROOT / "integrations/lerobot/.venv/bin/python"))
SPEEDS = (0.5, 1.0, 1.5)
MAX_STEPS = 20  # at 1x; 0.5x gets 40. Enough for several chunks of k = 5 actions each.


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """``ws://`` URL of the tiny checkpoint served by the plugin's interpreter (stopped with SIGTERM after)."""
    pytest.importorskip("libero")
    if not PLUGIN_PYTHON.is_file():
        pytest.skip(f"no LeRobot plugin interpreter at {PLUGIN_PYTHON} (set TEMPOVLA_LEROBOT_PYTHON)")
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    ckpt = tmp_path_factory.mktemp("lerobot") / "tiny_smolvla_tempo"
    subprocess.run(
        [str(PLUGIN_PYTHON), "-m", "lerobot_policy_tempo.tiny", str(ckpt)], check=True, env=env, capture_output=True
    )
    cmd = [str(PLUGIN_PYTHON.parent / "tempovla"), "serve", "--lerobot", str(ckpt), "--port", "0", "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert "listening on ws://" in line, f"the LeRobot server did not start: {line!r}"
        yield line.split("listening on ")[1].split()[0]
    finally:
        proc.terminate()
        assert proc.wait(30) == 0  # an orderly shutdown


def test_a_lerobot_checkpoint_served_from_its_venv_is_evaluated_across_speeds(served, tmp_path):
    out = tmp_path / "eval.json"
    cmd = [
        *(str(Path(sys.executable).parent / "tempovla"), "eval", "--policy", f"tiny={served}"),
        *("--suite", "libero_object", "--tasks", "0", "--episodes-per-task", "2"),
        *("--speeds", ",".join(f"{s:g}" for s in SPEEDS), "--max-steps", str(MAX_STEPS), "--json", str(out)),
    ]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    assert res.returncode == 0, res.stderr[-2000:]
    result = json.loads(out.read_text())
    rows = {(r["condition"], r["episode"]): r for r in result["per_episode"]}
    # the episodes log holds each episode's end-effector path as well
    log = [json.loads(line) for line in out.with_suffix(".episodes.jsonl").read_text().splitlines()[1:]]
    paths = {(r["condition"], r["episode"]): np.asarray(r["path"]) for r in log}
    assert set(rows) == {(f"fixed:{s:g}", ep) for s in SPEEDS for ep in (0, 1)}
    for (cond, _), r in rows.items():
        speed = float(cond.split(":")[1])
        assert r["error"] is None and r["chunk_speeds"] and set(r["chunk_speeds"]) == {speed}
        assert r["budget"] == (2 * MAX_STEPS if speed < 1 else MAX_STEPS) and r["steps"] == r["budget"]
    # Same episode, same noise seed, same initial state: only the speed differs, and the first chunk already moves
    # the arm differently (the text prefix reaches the policy).
    for ep in (0, 1):
        slow, fast = paths[("fixed:0.5", ep)], paths[("fixed:1.5", ep)]
        assert rows[("fixed:0.5", ep)]["noise_seed"] == rows[("fixed:1.5", ep)]["noise_seed"]
        assert np.abs(slow[:5] - fast[:5]).max() > 1e-6
    chunks = sum(len(r["chunk_speeds"]) for r in rows.values())
    round_trip_ms = 1000 * sum(r["policy_s"] for r in rows.values()) / chunks
    assert 0 < round_trip_ms < 10_000
    host_port = served.removeprefix("ws://")
    with urllib.request.urlopen(f"http://{host_port}/healthz", timeout=30) as r:
        health = json.loads(r.read())
    assert health["stats"]["errors"] == 0 and health["stats"]["served"] >= chunks
    assert result["config"]["checkpoints"]["tiny"] == health["model"]["checkpoint"]
    print(f"\n{len(rows)} episodes, {chunks} chunks, round trip {round_trip_ms:.1f} ms per chunk, eval {wall:.0f} s")
