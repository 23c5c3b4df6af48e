"""The policy server and client on loopback, with a real (tiny) trained checkpoint and no mocks.

Faults from the issue, each answered or survived with another client unaffected: a malformed frame, a client killed
mid-request, a server restart, a wrong token. Plus: the served chunk equals the local model's, batching does not change
a seeded chunk, the broker's k-step / prefetch / speed-change rules, and the light client's imports.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("websockets")
pytest.importorskip("msgpack")

from websockets.sync.client import connect  # noqa: E402

from tempovla.data.episodes import write_episodes  # noqa: E402
from tempovla.policy.config import ModelConfig, TrainConfig  # noqa: E402
from tempovla.policy.synthetic import reach_episodes  # noqa: E402
from tempovla.policy.train import load_policy, train  # noqa: E402
from tempovla.serve.client import ChunkBroker, PolicyClient  # noqa: E402
from tempovla.serve.protocol import PROTOCOL_VERSION, RemoteError, infer_request, pack, unpack  # noqa: E402
from tempovla.serve.server import PolicyServer, load_server  # noqa: E402

pytestmark = pytest.mark.policy
TOKEN = "s3cret-token-for-tests"
INSTRUCTION = "lift the red block"
STATE = np.linspace(-0.1, 0.1, 10).astype(np.float32)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A real soft-prompt checkpoint trained for 3 steps (seconds on a CPU): the plumbing matters here, not skill."""
    root = tmp_path_factory.mktemp("serve")
    write_episodes(root / "reach.hdf5", reach_episodes(4, seed=2), compression=None)
    model_cfg = ModelConfig(
        conditioning="soft_prompt",
        d_model=32,
        num_heads=4,
        prefix_layers=1,
        expert_layers=1,
        mod_hidden=16,
        max_text_tokens=16,
    )
    train_cfg = TrainConfig(
        data=str(root / "reach.hdf5"), speeds=(0.5, 1.0, 1.5), steps=3, batch_size=8, warmup_steps=1, log_every=1
    )
    train(train_cfg, model_cfg, root / "run", progress=False)
    return root / "run"


@pytest.fixture(scope="module")
def server(run):
    srv = load_server(run, port=0, token=TOKEN).start()
    yield srv
    srv.stop()


def client(server, **kw) -> PolicyClient:
    return PolicyClient(server.url, token=kw.pop("token", TOKEN), timeout=kw.pop("timeout", 20), **kw)


def raw(server, token=TOKEN):
    """A bare websocket, to send frames the client library would never produce."""
    ws = connect(
        server.url, additional_headers={"Authorization": f"Bearer {token}"}, proxy=None, compression=None, legacy=True
    )
    assert unpack(ws.recv(timeout=10))["type"] == "metadata"
    return ws


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ------------------------------------------------------------------------------------------------------ answers
def test_served_chunk_equals_the_local_model_and_metadata_is_reported(run, server):
    with client(server) as c:
        assert c.metadata["layout"] == "libero" and c.metadata["training_speeds"] == [0.5, 1.0, 1.5]
        assert c.metadata["horizon"] == 10 and c.metadata["action_dim"] == 7 and c.metadata["state_dim"] == 10
        got = c.infer({"state": STATE}, INSTRUCTION, 1.5, seed=11)
    model = load_policy(run)
    noise = torch.randn(1, 10, 7, generator=torch.Generator().manual_seed(11))
    want = model.sample_actions({"state": STATE, "instruction": INSTRUCTION}, speed=1.5, noise=noise)[0].numpy()
    assert got.shape == (10, 7) and got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)


def test_health_endpoint_reports_the_model_and_needs_the_token(server):
    url = f"http://{server.host}:{server.port}/healthz"
    req = urllib.request.Request(url, headers={"Authorization": f"Bearer {TOKEN}"})
    body = json.loads(urllib.request.urlopen(req, timeout=10).read())
    assert body["ok"] is True and body["model"]["horizon"] == 10 and body["model"]["layout"] == "libero"
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(url, timeout=10)
    assert err.value.code == 401 and json.loads(err.value.read())["code"] == "unauthorized"


def test_concurrent_clients_are_batched_without_changing_their_chunks(server):
    seeds = [1, 2, 3, 4]
    speeds = [0.5, 0.75, 1.0, 1.5]
    clients = [client(server) for _ in seeds]
    alone = [c.infer({"state": STATE}, INSTRUCTION, s, seed=k) for c, s, k in zip(clients, speeds, seeds, strict=True)]
    results: dict[int, dict] = {}
    barrier = threading.Barrier(len(clients))

    def go(i: int) -> None:
        barrier.wait()
        for _ in range(5):
            results[i] = clients[i].infer_full({"state": STATE}, INSTRUCTION, speeds[i], seed=seeds[i])
            np.testing.assert_allclose(results[i]["actions"], alone[i], rtol=0, atol=1e-5)

    threads = [threading.Thread(target=go, args=(i,)) for i in range(len(clients))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert len(results) == 4
    assert max(r["timing"]["batch"] for r in results.values()) >= 1
    assert not np.allclose(alone[0], alone[3])  # the speed (and seed) reached the model per request
    for c in clients:
        c.close()


# ------------------------------------------------------------------------------------------------------- faults
def test_malformed_frames_get_structured_errors_and_the_connection_stays_usable(server):
    ws = raw(server)
    other = client(server)
    bad = [
        (b"\xc1garbage", "bad_frame"),
        ("a text frame", "bad_frame"),
        (pack({"type": "infer", "id": 1})[:-3] + b"", "bad_frame"),
        (__import__("msgpack").packb({"v": PROTOCOL_VERSION + 1, "type": "infer", "id": 2}), "bad_version"),
        (pack({"type": "launch", "id": 3}), "bad_request"),
        (pack(infer_request(4, {"state": np.zeros(3)}, INSTRUCTION, 1.0)), "bad_request"),
        (pack(infer_request(5, {"state": STATE}, INSTRUCTION, float("nan"))), "bad_request"),
        (pack(infer_request(6, {"state": STATE}, INSTRUCTION, 4.0)), "bad_request"),  # outside the soft-prompt anchors
        (pack(infer_request(7, {"state": np.full(10, np.inf)}, INSTRUCTION, 1.0)), "bad_request"),
        (pack({**infer_request(8, {"state": STATE}, INSTRUCTION, 1.0), "num_steps": 10**6}), "bad_request"),
    ]
    for frame, code in bad:
        ws.send(frame)
        answer = unpack(ws.recv(timeout=20))
        assert answer["type"] == "error" and answer["code"] == code, (frame[:20], answer)
        assert isinstance(answer["message"], str) and "\n" not in answer["message"]
        # Someone else's request in between is served as usual.
        assert other.infer({"state": STATE}, INSTRUCTION, 1.0).shape == (10, 7)
    ws.send(pack(infer_request(9, {"state": STATE}, INSTRUCTION, 1.0)))
    answer = unpack(ws.recv(timeout=20))
    assert answer["type"] == "actions" and answer["id"] == 9 and answer["actions"].shape == (10, 7)
    ws.close()
    other.close()


def test_wrong_token_is_refused_never_logged_and_others_are_unaffected(server, caplog):
    good = client(server)
    good.connect()
    with caplog.at_level(logging.DEBUG):
        for token in ("wrong-token", TOKEN + "x", None):
            with pytest.raises(RemoteError) as err:
                PolicyClient(server.url, token=token, retry_for=0).connect()
            assert err.value.code == "unauthorized"
    assert "wrong-token" not in caplog.text and TOKEN not in caplog.text
    assert "rejected a connection" in caplog.text
    assert good.infer({"state": STATE}, INSTRUCTION, 1.0).shape == (10, 7)
    assert good.health()["stats"]["rejected"] >= 3
    good.close()


LIGHT_CLIENT = textwrap.dedent(
    """
    import sys, numpy as np
    from tempovla.serve.client import ChunkBroker, PolicyClient
    c = PolicyClient(sys.argv[1], token=sys.argv[2], timeout=30)
    b = ChunkBroker(c, "lift the red block", execute_steps=10, speed=1.0)
    for _ in range(12):
        assert b.act({"state": np.zeros(10, np.float32)}).shape == (7,)
    assert b.stats["requests"] == 2
    print("heavy:" + ",".join(m for m in ("torch", "mujoco", "robosuite", "libero") if m in sys.modules))
    if len(sys.argv) > 3:  # the killed-mid-request client: send a slow request, say so, and wait to be killed
        c._ws.send(__import__("tempovla.serve.protocol", fromlist=["x"]).pack(
            {"type": "infer", "id": 99, "obs": {"state": np.zeros(10, np.float32)},
             "instruction": "x", "speed": 1.0, "num_steps": 100}))
        print("sent", flush=True)
        __import__("time").sleep(60)
    """
)


def test_light_client_imports_no_torch_or_simulator(server):
    out = subprocess.run(
        [sys.executable, "-c", LIGHT_CLIENT, server.url, TOKEN], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "heavy:"


def test_client_killed_mid_request_does_not_disturb_the_server(server):
    with client(server) as other:
        before = other.health()["stats"]
        proc = subprocess.Popen(
            [sys.executable, "-c", LIGHT_CLIENT, server.url, TOKEN, "die"], stdout=subprocess.PIPE, text=True
        )
        try:
            lines = [proc.stdout.readline() for _ in range(2)]
            assert lines[-1].strip() == "sent", lines
            os.kill(proc.pid, signal.SIGKILL)  # its 100-step request is still in the model's queue or running
        finally:
            proc.kill()
            proc.wait(10)
        # The other client keeps being served while the dead one's answer is dropped.
        for _ in range(3):
            assert other.infer({"state": STATE}, INSTRUCTION, 1.0).shape == (10, 7)
        deadline = time.monotonic() + 20
        while other.health()["stats"]["open_connections"] != before["open_connections"]:
            assert time.monotonic() < deadline, "the killed client's connection was never cleaned up"
            time.sleep(0.1)
        after = other.health()["stats"]
        assert after["served"] >= before["served"] + 3 + 2  # the light client's 2 chunks and the other's 3


def test_server_restart_in_process_the_client_reconnects(run, server):
    """A fresh server on the same port (the model object reused, so the test takes a second, not a reload)."""
    port = free_port()
    meta = server.metadata
    srv = PolicyServer(server.worker.model, meta, port=port).start()
    c = PolicyClient(srv.url, timeout=20, retry_for=30)
    other = client(server)
    try:
        first = c.infer({"state": STATE}, INSTRUCTION, 1.0, seed=5)
        srv.stop()
        with pytest.raises(ConnectionError):  # down: a client with no patience says so in one line
            PolicyClient(srv.url, retry_for=0).connect()
        assert other.infer({"state": STATE}, INSTRUCTION, 1.0).shape == (10, 7)  # the other server is untouched
        srv = PolicyServer(server.worker.model, meta, port=port).start()
        second = c.infer({"state": STATE}, INSTRUCTION, 1.0, seed=5)
        np.testing.assert_array_equal(first, second)
        assert c.reconnects == 1
    finally:
        c.close()
        other.close()
        srv.stop()


@pytest.mark.slow
def test_server_process_killed_and_restarted_the_client_reconnects(run):
    port = free_port()
    cmd = [sys.executable, "-m", "tempovla.serve.cli", "--run", str(run), "--port", str(port), "--quiet"]

    def start() -> subprocess.Popen:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = proc.stdout.readline()
        assert "listening on" in line, proc.stderr.read() if proc.poll() is not None else line
        return proc

    proc = start()
    c = PolicyClient(f"ws://127.0.0.1:{port}", timeout=20, retry_for=60)
    try:
        first = c.infer({"state": STATE}, INSTRUCTION, 1.0, seed=5)
        proc.kill()  # SIGKILL: no goodbye, the client finds a dead socket
        proc.wait(10)
        proc = start()
        second = c.infer({"state": STATE}, INSTRUCTION, 1.0, seed=5)
        np.testing.assert_allclose(first, second, rtol=0, atol=1e-5)  # same checkpoint, same seed, new process
        assert c.reconnects >= 1
    finally:
        c.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0  # SIGTERM is an orderly shutdown


def test_distinct_prompts_cannot_grow_the_server_without_bound(server):
    port = free_port()
    srv = PolicyServer(server.worker.model, server.metadata, port=port, max_prompt_cache=3).start()
    try:
        with PolicyClient(srv.url, timeout=20) as c:
            for i in range(6):
                c.infer({"state": STATE}, f"{INSTRUCTION} number {i}", 1.0)
            stats = c.health()["stats"]
        assert len(server.worker.model.text_encoder) <= 3
        assert stats["prompt_cache_evictions"] >= 3
    finally:
        srv.stop()


# ------------------------------------------------------------------------------------------------------- broker
def test_broker_executes_k_steps_per_query_and_applies_a_speed_change_at_the_next_chunk(server):
    c = client(server)
    broker = ChunkBroker(c, INSTRUCTION, execute_steps=4, speed=1.0, seed=100)
    obs = {"state": STATE}
    actions, speeds = [], []
    for step in range(12):
        if step == 6:
            broker.set_speed(1.5)  # mid-chunk: chunk 1 (steps 4..7) keeps 1.0, chunk 2 (steps 8..) runs at 1.5
        actions.append(broker.act(obs))
        speeds.append(broker.chunk_speed)
    assert broker.stats["requests"] == 3 and broker.stats["chunks"] == 3
    assert speeds == [1.0] * 8 + [1.5] * 4
    for i, speed in enumerate((1.0, 1.0, 1.5)):  # chunk i used seed 100 + i: its first 4 actions were executed
        want = c.infer(obs, INSTRUCTION, speed, seed=100 + i)[:4]
        np.testing.assert_allclose(np.stack(actions[4 * i : 4 * i + 4]), want, rtol=0, atol=1e-5)
    broker.close()
    c.close()


def test_broker_prefetch_aligns_the_next_chunk_and_discards_stale_speeds(server):
    c = client(server)
    broker = ChunkBroker(c, INSTRUCTION, execute_steps=4, speed=1.0, prefetch=2, seed=200)
    obs = {"state": STATE}
    actions = [broker.act(obs) for _ in range(8)]
    # Chunk 1 was requested 2 steps before chunk 0 ran out: its first 2 actions were covered by chunk 0.
    want = c.infer(obs, INSTRUCTION, 1.0, seed=201)[2:6]
    np.testing.assert_allclose(np.stack(actions[4:8]), want, rtol=0, atol=1e-5)
    assert broker.stats["requests"] == 3  # chunk 2 is already prefetched
    broker.set_speed(0.5)  # the prefetched chunk 2 was asked at 1.0: it must never run
    broker.act(obs)
    assert broker.chunk_speed == 0.5 and broker.stats["discarded"] == 1
    broker.close()
    c.close()


def test_broker_never_blocks_when_asked_not_to(server):
    c = client(server)
    broker = ChunkBroker(c, INSTRUCTION, execute_steps=10, speed=1.0)
    obs = {"state": STATE}
    # Had it waited for the chunk it would return an action; None says the request is in flight and the loop holds
    # (no wall-clock bound: this machine is shared and noisy).
    first = broker.act(obs, block=False)
    assert first is None
    assert broker.stats["late_steps"] == 1
    broker.wait_pending(20)
    assert broker.act(obs, block=False).shape == (7,)
    broker.close()
    c.close()
