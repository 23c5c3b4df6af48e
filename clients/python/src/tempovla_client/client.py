"""The robot-side client of ``tempovla serve`` and a chunk broker for control loops.

Imports numpy, msgpack and websockets only: no torch, no simulator, no tempovla, so it installs on a robot computer
alone (``pip install ./clients/python``, the ``tempovla-client`` distribution; its tests check ``sys.modules``).

* :class:`PolicyClient`: one synchronous websocket connection; ``infer(obs, instruction, speed) -> (H, D)`` chunk. It
  reconnects (with back-off, for up to ``retry_for`` seconds) when the server restarts or the network drops, and
  resends the request, which is safe because inference has no side effects.
* :class:`ChunkBroker`: keeps the current chunk and executes ``execute_steps`` (k = 10, as on the paper's real robot)
  actions of it per query; optionally prefetches the next chunk ``prefetch`` steps before the current one runs out;
  takes a speed change at any time. ``act(obs, block=False)`` never waits on the network: a control loop gets ``None``
  when no chunk is ready and sends its own safe hold action.
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections import deque
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass
from typing import Any

import numpy as np

from tempovla_client.protocol import (
    MAX_FRAME_BYTES,
    ProtocolError,
    RemoteError,
    infer_request,
    pack,
    unpack,
    wire_logger,
)

__all__ = ["DEFAULT_URL", "ChunkBroker", "PolicyClient", "check_speed"]

DEFAULT_URL = "ws://127.0.0.1:8765"


def check_speed(speed: float, what: str = "speed") -> float:
    """``speed`` as a float, or a ``ValueError`` unless it is a finite number > 0 (the server's range rule is its own:
    it refuses or clamps a speed outside the policy's training range, see the metadata's ``speed_range``)."""
    try:
        s = float(speed)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number, got {speed!r}") from None
    if not math.isfinite(s) or s <= 0:
        raise ValueError(f"{what} must be a positive finite number, got {speed!r}")
    return s


class PolicyClient:
    """A synchronous client of one policy server.

    Args:
        url: ``ws://host:port`` of the server.
        token: the bearer token, when the server was started with ``--token-env``.
        timeout: seconds to wait for one answer before giving up on it (the connection is then dropped, so a late
            answer can never be taken for the next request's).
        retry_for: seconds to keep reconnecting after the connection is lost (a server restart); 0 = fail at once.
        connect_timeout: seconds for one connection attempt.
    """

    def __init__(
        self,
        url: str = DEFAULT_URL,
        *,
        token: str | None = None,
        timeout: float = 10.0,
        retry_for: float = 30.0,
        connect_timeout: float = 5.0,
    ) -> None:
        if not url.startswith(("ws://", "wss://")):
            raise ValueError(f"server url must start with ws:// or wss://, got {url!r}")
        self.url = url.rstrip("/")
        self._token = token
        self.timeout = timeout
        self.retry_for = retry_for
        self.connect_timeout = connect_timeout
        self._ws: Any = None
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self.metadata: dict[str, Any] = {}
        self.reconnects = 0

    # ------------------------------------------------------------------------------------------------ connection
    def connect(self) -> dict[str, Any]:
        """Open the connection (retrying for ``retry_for`` s) and return the model metadata the server sends."""
        with self._lock:
            self._ensure_connected()
            return self.metadata

    def close(self) -> None:
        with self._lock:
            self._drop()

    def __enter__(self) -> PolicyClient:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _drop(self) -> None:
        if self._ws is not None:
            try:
                self._ws.close()
            except Exception:  # noqa: BLE001 - closing a broken socket may fail; it is gone either way
                pass
            self._ws = None

    def _open_once(self) -> None:
        from websockets.exceptions import InvalidStatus
        from websockets.sync.client import connect

        headers = {"Authorization": f"Bearer {self._token}"} if self._token else None
        try:
            ws = connect(
                self.url,
                additional_headers=headers,
                open_timeout=self.connect_timeout,
                max_size=MAX_FRAME_BYTES,
                compression=None,
                proxy=None,  # a robot talks to its policy server directly, never through an HTTP proxy
                logger=wire_logger("tempovla_client.websockets"),
                legacy=True,  # a plain connection object whose lifetime this class manages
            )
        except InvalidStatus as exc:
            if exc.response.status_code == 401:
                raise RemoteError("unauthorized", "the server refused the bearer token") from None
            raise
        try:
            hello = unpack(ws.recv(timeout=self.timeout))
        except Exception:
            ws.close()
            raise
        if hello.get("type") != "metadata":
            ws.close()
            raise ProtocolError("bad_frame", f"expected a metadata message first, got {hello.get('type')!r}")
        self._ws = ws
        self.metadata = hello["model"]

    def _ensure_connected(self) -> None:
        if self._ws is not None:
            return
        deadline = time.monotonic() + self.retry_for
        delay = 0.05
        while True:
            try:
                self._open_once()
                return
            except RemoteError:
                raise  # a wrong token does not get better by retrying
            except (OSError, TimeoutError, EOFError) as exc:
                last: Exception = exc
            except Exception as exc:  # noqa: BLE001 - websockets' handshake errors (server still starting up)
                last = exc
            if time.monotonic() + delay > deadline:
                raise ConnectionError(f"cannot reach the policy server at {self.url}: {last}") from last
            time.sleep(delay)
            delay = min(delay * 2, 1.0)

    def _roundtrip(self, message: dict[str, Any]) -> dict[str, Any]:
        """Send one message and return its answer, reconnecting and resending once per lost connection."""
        from websockets.exceptions import ConnectionClosed

        with self._lock:
            deadline = time.monotonic() + self.retry_for
            while True:
                self._ensure_connected()
                try:
                    self._ws.send(pack(message))
                    answer = unpack(self._ws.recv(timeout=self.timeout))
                except TimeoutError:
                    self._drop()
                    raise TimeoutError(f"no answer from {self.url} within {self.timeout} s") from None
                except (ConnectionClosed, OSError) as exc:
                    self._drop()
                    self.reconnects += 1
                    if time.monotonic() > deadline:
                        raise ConnectionError(f"lost the connection to {self.url}: {exc}") from exc
                    continue
                if answer.get("id") != message.get("id"):
                    self._drop()
                    raise ProtocolError("bad_frame", f"answer id {answer.get('id')!r} != request id {message['id']}")
                if answer["type"] == "error":
                    raise RemoteError(str(answer.get("code")), str(answer.get("message")))
                return answer

    # ---------------------------------------------------------------------------------------------------- calls
    def health(self) -> dict[str, Any]:
        """``{"ok", "model", "stats"}`` from the server."""
        return self._roundtrip({"type": "health", "id": next(self._ids)})

    def wire_obs(self, obs: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """The part of an observation the model reads: ``state`` and one image per configured camera.

        A camera may be given as ``images/<key>`` or as the simulator's own ``<key>``. When the model's metadata names
        ``state_keys`` (``[[key, width], ...]``, a policy trained on another state than the simulator's flat
        ``state``, such as LeRobot's LIBERO state) and ``obs`` holds them all, ``state`` is those keys concatenated in
        that order; otherwise ``obs["state"]`` is sent as it is (the caller composed it).
        """
        keys = self.metadata.get("state_keys") or ()
        if keys and all(k in obs for k, _ in keys):
            parts = []
            for key, width in keys:
                part = np.asarray(obs[key], dtype=np.float32).reshape(-1)
                if part.size != width:
                    raise ValueError(f"observation {key!r} has {part.size} values, the served model reads {width}")
                parts.append(part)
            out = {"state": np.concatenate(parts)}
        elif "state" not in obs:
            raise ValueError(f"observation has no 'state' (keys: {', '.join(sorted(obs)) or 'none'})")
        else:
            out = {"state": np.asarray(obs["state"], dtype=np.float32)}
        for key in self.metadata.get("image_keys", ()):
            img = obs.get(f"images/{key}", obs.get(key))
            if img is None:
                raise ValueError(f"observation has no camera image {key!r} (the served model reads it)")
            out[f"images/{key}"] = np.ascontiguousarray(img, dtype=np.uint8)
        return out

    def infer_full(
        self,
        obs: Mapping[str, Any],
        instruction: str,
        speed: float,
        *,
        seed: int | None = None,
        num_steps: int | None = None,
        draw: int | None = None,
    ) -> dict[str, Any]:
        """The whole ``actions`` answer, as the server sent it (offsets for an ``action_origin`` policy; :meth:`infer`
        adds the origin): ``actions`` (H, D) float32, ``speed`` (served), ``requested_speed``,
        ``clamped``, ``timing``. ``draw`` (with ``seed``) picks the seed's (draw+1)-th noise draw (docs/serve.md)."""
        if not self.metadata:
            self.connect()
        msg = infer_request(
            next(self._ids), self.wire_obs(obs), instruction, speed, num_steps=num_steps, seed=seed, draw=draw
        )
        return self._roundtrip(msg)

    def infer(
        self,
        obs: Mapping[str, Any],
        instruction: str,
        speed: float,
        *,
        seed: int | None = None,
        num_steps: int | None = None,
        draw: int | None = None,
    ) -> np.ndarray:
        """An ``(H, D)`` float32 chunk of actions for ``obs`` at ``speed`` (``seed``, ``draw``: :meth:`infer_full`).

        Raises:
            RemoteError: the server refused the request (``bad_request``, ``unauthorized``, ...); not retried.
            ConnectionError: the server stayed unreachable for ``retry_for`` seconds.
            TimeoutError: no answer within ``timeout`` seconds.
        """
        answer = self.infer_full(obs, instruction, speed, seed=seed, num_steps=num_steps, draw=draw)
        return self.to_world(answer["actions"], obs)

    def to_world(self, actions: np.ndarray, obs: Mapping[str, Any]) -> np.ndarray:
        """A served chunk as the robot executes it. A policy that predicts targets relative to the hand (its
        metadata names ``action_origin``, docs/serve.md) answers offsets: ``obs[action_origin]`` (the hand's position
        the chunk was asked at) is added to the first three columns. Any other chunk is returned as it is.

        Raises:
            ValueError: the observation lacks ``action_origin`` or it is not a 3-vector.
        """
        key = self.metadata.get("action_origin")
        if not key:
            return actions
        if key not in obs:
            raise ValueError(f"the served policy predicts targets relative to obs[{key!r}], absent from the obs")
        origin = np.asarray(obs[key], dtype=np.float64).reshape(-1)
        if origin.shape != (3,):
            raise ValueError(f"obs[{key!r}] must be a 3-vector (the hand's position), got shape {origin.shape}")
        out = np.array(actions, copy=True)
        out[..., :3] += origin.astype(out.dtype)
        return out

    def __call__(self, obs: Mapping[str, Any], instruction: str, speed: float) -> np.ndarray:
        """A chunk policy for :func:`tempovla.control.rollout.rollout`."""
        return self.infer(obs, instruction, speed)


@dataclass
class _Pending:
    future: Future
    speed: float
    moved: int = 0  # actions executed since the request's observation: the new chunk starts that far in


class ChunkBroker:
    """Executes action chunks from a :class:`PolicyClient`, k steps per query, with optional prefetch.

    Call :meth:`act` once per control step with the current observation. Speeds set with :meth:`set_speed` (from any
    thread) apply to the next chunk requested; a prefetched chunk of the old speed is discarded, never executed.

    Args:
        client: a connected or connectable client.
        instruction: the task instruction sent with every request.
        execute_steps: k, actions executed per chunk before the next one is used.
        speed: the initial commanded speed.
        prefetch: request the next chunk this many steps before the current one runs out (0 = request only when it
            has run out). The new chunk is aligned: the actions for steps that the old chunk executed meanwhile are
            skipped, so it needs ``horizon >= prefetch + execute_steps`` to keep k actions per chunk.
        seed: a base seed for the server's noise (chunk i uses ``seed + i``), for reproducible runs; None = random.
        latency_window: how many recent request latencies :attr:`stats` summarises.
    """

    def __init__(
        self,
        client: PolicyClient,
        instruction: str,
        *,
        execute_steps: int = 10,
        speed: float = 1.0,
        prefetch: int = 0,
        seed: int | None = None,
        latency_window: int = 1000,
    ) -> None:
        if execute_steps < 1:
            raise ValueError(f"execute_steps must be >= 1, got {execute_steps}")
        if prefetch < 0:
            raise ValueError(f"prefetch must be >= 0, got {prefetch}")
        self.client = client
        if not client.metadata:  # the camera keys to send come from the server's metadata
            client.connect()
        self.instruction = instruction
        self.execute_steps = int(execute_steps)
        self.prefetch = int(prefetch)
        self.seed = seed
        self._speed = check_speed(speed)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tempovla-broker")
        self._pending: _Pending | None = None
        self._chunk: np.ndarray | None = None
        self._next = 0
        self._end = 0
        self._chunk_speed = math.nan
        self._chunk_index = 0
        self._latencies: deque[float] = deque(maxlen=latency_window)
        self.counts = {"requests": 0, "chunks": 0, "actions": 0, "late_steps": 0, "discarded": 0, "errors": 0}
        self.last_error: str | None = None

    # ------------------------------------------------------------------------------------------------ speed
    @property
    def speed(self) -> float:
        return self._speed

    def set_speed(self, speed: float) -> None:
        """Command a new speed; it applies from the next chunk on (a float store: safe from any thread)."""
        self._speed = check_speed(speed)

    @property
    def chunk_speed(self) -> float:
        """The speed of the chunk being executed (NaN before the first one)."""
        return self._chunk_speed

    # --------------------------------------------------------------------------------------------------- steps
    def act(self, obs: Mapping[str, Any], *, block: bool = True, timeout: float | None = None) -> np.ndarray | None:
        """The action for this control step, or ``None`` (``block=False`` only) when no chunk is ready in time.

        Args:
            obs: the current observation (``state`` and the model's camera images).
            block: wait for a chunk that is not there yet; with ``False`` the call never waits on the network.
            timeout: with ``block``, seconds to wait before raising ``TimeoutError``.
        """
        if self._next >= self._end:  # the current chunk is used up (or there is none yet)
            if not self._take_next(obs, block, timeout):
                self.counts["late_steps"] += 1
                return None
        if self.prefetch and self._pending is None and self._end - self._next <= self.prefetch:
            self._request(obs)
        action = self._chunk[self._next]
        self._next += 1
        self.counts["actions"] += 1
        if self._pending is not None:
            self._pending.moved += 1
        return action

    def _take_next(self, obs: Mapping[str, Any], block: bool, timeout: float | None) -> bool:
        """Make the next chunk current; False when it is not there (yet)."""
        while True:
            if self._pending is None:
                self._request(obs)
            pending = self._pending
            if not block and not pending.future.done():
                return False
            try:
                chunk = pending.future.result(timeout=timeout if block else 0)
            except FutureTimeout:
                raise TimeoutError(f"no chunk within {timeout} s") from None
            except Exception as exc:
                self._pending = None
                self.counts["errors"] += 1
                self.last_error = f"{exc.__class__.__name__}: {exc}"
                if block:
                    raise
                return False
            self._pending = None
            if pending.speed != self._speed:  # commanded speed changed meanwhile: never execute a stale-speed chunk
                self.counts["discarded"] += 1
                continue
            start = pending.moved
            end = min(len(chunk), start + self.execute_steps)
            if start >= end:  # it arrived so late that the old chunk covered all of its steps
                self.counts["discarded"] += 1
                continue
            self._chunk, self._next, self._end = chunk, start, end
            self._chunk_speed = pending.speed
            self.counts["chunks"] += 1
            return True

    def _request(self, obs: Mapping[str, Any]) -> None:
        # Copy what is sent: the caller's arrays may be overwritten by the next sensor read before the request leaves.
        wire = {k: np.array(v, copy=True) for k, v in obs.items() if _is_read(k, self.client)}
        speed = self._speed
        seed = None if self.seed is None else self.seed + self._chunk_index
        self._chunk_index += 1
        self.counts["requests"] += 1

        def call() -> np.ndarray:
            t0 = time.perf_counter()
            chunk = self.client.infer(wire, self.instruction, speed, seed=seed)
            self._latencies.append(time.perf_counter() - t0)
            return chunk

        self._pending = _Pending(self._pool.submit(call), speed)

    def wait_pending(self, timeout: float | None = None) -> None:
        """Block until an in-flight request has finished (tests, orderly shutdown)."""
        if self._pending is not None:
            try:
                self._pending.future.result(timeout=timeout)
            except Exception:  # noqa: BLE001 - the next act() reports and counts it
                pass

    def reset(self) -> None:
        """Forget the current chunk (a new episode); an in-flight request is left to finish and discarded."""
        self._pending = None
        self._chunk, self._next, self._end = None, 0, 0
        self._chunk_speed = math.nan

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

    @property
    def stats(self) -> dict[str, Any]:
        """Counters plus request latency (ms) p50 / p99 / max over the recent window."""
        lat = np.asarray(self._latencies, dtype=np.float64) * 1000
        summary = (
            {
                "p50_ms": float(np.percentile(lat, 50)),
                "p99_ms": float(np.percentile(lat, 99)),
                "max_ms": float(lat.max()),
            }
            if lat.size
            else {}
        )
        return {**self.counts, "latency": summary}


def _is_read(key: str, client: PolicyClient) -> bool:
    """Whether the served model reads observation ``key``: the state, a camera, or one of its ``state_keys``."""
    if key == "state" or key.startswith("images/"):
        return True
    meta = client.metadata
    return key in meta.get("image_keys", ()) or any(key == k for k, _ in meta.get("state_keys") or ())
