"""tempovla-client against a real ``tempovla serve``, from a venv that has the client package alone.

The server: ``tempovla serve`` itself, run as a subprocess by the interpreter named in ``TEMPOVLA_SERVER_PYTHON`` (a
venv with tempovla installed; ``.ci/run`` passes the main one), serving a tiny policy that ``serve_tiny_run.py``
trains for 3 steps. A real server rather than a stub written here, because the point is that two separately installed
packages agree on ``docs/serve.md``; a stub would share this package's own encoding and test nothing of that. Without
the variable the server tests are skipped (with the reason) and only the offline protocol checks run.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import msgpack
import numpy as np
import pytest

from tempovla_client import PROTOCOL_VERSION, ChunkBroker, PolicyClient, ProtocolError, RemoteError
from tempovla_client.protocol import infer_request, pack, unpack

HERE = Path(__file__).parent
INSTRUCTION = "lift the red block"
STATE = np.linspace(-0.1, 0.1, 10).astype(np.float32)  # the synthetic reach task's 10-dim state


# --------------------------------------------------------------------------------------------- offline: the format
def test_frames_round_trip_arrays_exactly_and_refuse_objects():
    msg = infer_request(7, {"state": STATE, "images/cam": np.zeros((4, 4, 3), np.uint8), "secret": 1}, "x", 1.25)
    out = unpack(pack(msg))
    assert out["v"] == PROTOCOL_VERSION and out["type"] == "infer" and out["speed"] == 1.25
    assert set(out["obs"]) == {"state", "images/cam"}  # other keys never leave the robot
    np.testing.assert_array_equal(out["obs"]["state"], STATE)
    assert out["obs"]["state"].dtype == np.float32
    evil = msgpack.packb(
        {"v": PROTOCOL_VERSION, "type": "x", "a": {"__nd__": 1, "dtype": "|O", "shape": [1], "data": b"\0" * 8}}
    )
    with pytest.raises(ProtocolError) as err:
        unpack(evil)
    assert err.value.code == "bad_frame"
    with pytest.raises(ProtocolError) as err:
        unpack(msgpack.packb({"v": PROTOCOL_VERSION + 1, "type": "infer"}))
    assert err.value.code == "bad_version"


def test_the_state_is_composed_from_the_served_state_keys_when_the_observation_has_them():
    c = PolicyClient("ws://127.0.0.1:9")  # never connected: wire_obs only reads the metadata
    c.metadata = {"state_keys": [["pos", 3], ["grip", 2]], "image_keys": ["cam"]}
    cam = np.zeros((4, 4, 3), np.uint8)
    obs = {"state": np.zeros(20), "pos": [1.0, 2.0, 3.0], "grip": np.array([4.0, 5.0]), "cam": cam, "other": 1}
    out = c.wire_obs(obs)
    assert set(out) == {"state", "images/cam"} and out["state"].dtype == np.float32
    np.testing.assert_array_equal(out["state"], [1, 2, 3, 4, 5])
    # a caller that composed the state itself (no state keys in its observation) sends it as it is
    np.testing.assert_array_equal(c.wire_obs({"state": STATE, "cam": cam})["state"], STATE)
    with pytest.raises(ValueError, match=r"observation 'grip' has 3 values, the served model reads 2"):
        c.wire_obs({**obs, "grip": [1, 2, 3]})


def test_targets_relative_to_the_hand_come_back_in_the_world_frame():
    c = PolicyClient("ws://127.0.0.1:9")  # never connected: to_world only reads the metadata
    chunk = np.array([[0.01, -0.02, 0.0, 0.0, 0.0, 0.0, 1.0, -1.0]] * 2, np.float32)
    obs = {"robot0_eef_pos": np.array([0.5, 0.25, 1.0])}
    np.testing.assert_array_equal(c.to_world(chunk, obs), chunk)  # no origin in the metadata: as served
    c.metadata = {"action_origin": "robot0_eef_pos"}
    world = c.to_world(chunk, obs)
    assert world.dtype == np.float32 and np.array_equal(chunk[:, 3:], world[:, 3:])
    np.testing.assert_allclose(world[:, :3], [[0.51, 0.23, 1.0]] * 2, rtol=0, atol=1e-7)
    with pytest.raises(ValueError, match=r"relative to obs\['robot0_eef_pos'\], absent from the obs"):
        c.to_world(chunk, {})
    with pytest.raises(ValueError, match="must be a 3-vector"):
        c.to_world(chunk, {"robot0_eef_pos": np.zeros(4)})


def test_the_client_imports_no_tempovla_torch_or_simulator():
    code = (
        "import sys, tempovla_client; print(','.join(m for m in ('tempovla', 'torch', 'mujoco') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == ""


# ----------------------------------------------------------------------------------------- against tempovla serve
@pytest.fixture(scope="module")
def server(tmp_path_factory):
    python = os.environ.get("TEMPOVLA_SERVER_PYTHON")
    if not python:
        pytest.skip("TEMPOVLA_SERVER_PYTHON is unset: no tempovla install to start `tempovla serve` from")
    root = tmp_path_factory.mktemp("served")
    proc = subprocess.Popen(
        [python, str(HERE / "serve_tiny_run.py"), str(root)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "HF_HUB_OFFLINE": "1"},
    )
    lines: list[str] = []
    url: list[str] = []
    ready = threading.Event()

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)
            if "listening on ws://" in line:
                url.append(line.split("listening on ")[1].split()[0])
                ready.set()
        ready.set()

    threading.Thread(target=read, daemon=True).start()
    ready.wait(300)
    if not url:
        proc.kill()
        pytest.fail("tempovla serve did not start:\n" + "".join(lines[-30:]))
    yield url[0]
    proc.terminate()
    assert proc.wait(30) == 0  # SIGTERM shuts the server down in order


def test_metadata_health_and_a_reproducible_chunk(server):
    with PolicyClient(server, timeout=30) as client:
        meta = client.metadata
        assert meta["state_dim"] == 10 and meta["horizon"] == 10 and meta["action_dim"] == 7
        assert meta["speed_range"] == [0.5, 1.5] and meta["out_of_range"] == "error"
        assert meta["image_keys"] == [] and meta["conditioning"] == "text"
        health = client.health()
        assert health["ok"] is True and health["model"] == meta
        first = client.infer_full({"state": STATE}, INSTRUCTION, 1.25, seed=5)
        chunk = first["actions"]
        assert chunk.shape == (10, 7) and chunk.dtype == np.float32 and np.all(np.isfinite(chunk))
        assert first["speed"] == first["requested_speed"] == 1.25 and first["clamped"] is False
        np.testing.assert_array_equal(client.infer({"state": STATE}, INSTRUCTION, 1.25, seed=5), chunk)
        assert not np.array_equal(client.infer({"state": STATE}, INSTRUCTION, 0.5, seed=5), chunk)  # speed reached it


def test_refusals_are_structured_and_the_connection_stays_usable(server):
    with PolicyClient(server, timeout=30) as client:
        with pytest.raises(RemoteError) as err:
            client.infer({"state": STATE}, INSTRUCTION, 9.0)  # the policy's range rule
        assert err.value.code == "bad_request" and "[0.5, 1.5]" in err.value.remote_message
        with pytest.raises(RemoteError) as err:
            client.infer({"state": np.zeros(3, np.float32)}, INSTRUCTION, 1.0)
        assert err.value.code == "bad_request" and "shape" in err.value.remote_message
        client._ws.send(b"\xc1 not msgpack")  # a frame this package would never produce
        assert unpack(client._ws.recv(timeout=30))["code"] == "bad_frame"
        assert client.infer({"state": STATE}, INSTRUCTION, 1.0).shape == (10, 7)


def test_broker_runs_k_actions_per_chunk_and_takes_a_speed_change_at_the_next(server):
    client = PolicyClient(server, timeout=30)
    broker = ChunkBroker(client, INSTRUCTION, execute_steps=4, speed=1.0, seed=100)
    actions, speeds = [], []
    for step in range(12):
        if step == 6:
            broker.set_speed(1.5)  # mid-chunk: chunk 1 (steps 4..7) keeps 1.0, chunk 2 runs at 1.5
        actions.append(broker.act({"state": STATE}))
        speeds.append(broker.chunk_speed)
    assert speeds == [1.0] * 8 + [1.5] * 4 and broker.stats["chunks"] == 3
    for i, speed in enumerate((1.0, 1.0, 1.5)):  # chunk i used seed 100 + i
        want = client.infer({"state": STATE}, INSTRUCTION, speed, seed=100 + i)[:4]
        np.testing.assert_array_equal(np.stack(actions[4 * i : 4 * i + 4]), want)
    broker.close()
    client.close()
