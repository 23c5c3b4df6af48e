"""The policy server: one checkpoint loaded once, action chunks at a per-request speed over a websocket.

Structure (why it looks like this):

* An asyncio websocket server (``websockets``) owns every connection. It only decodes, validates and answers; it never
  runs the model, so a slow forward pass cannot stall another client's health check or error reply.
* One inference thread owns the model. It takes the oldest request and every other request already waiting (up to
  ``max_batch``) and serves them in one batched ``sample_actions`` call, each with its own speed, instruction and noise.
  With four clients the fourth therefore waits for about one batched pass, not for three sequential ones.
* A request that fails inside a batch is retried alone, so one client's bad input never fails another's request.
* A bearer token, when set, is checked in the HTTP upgrade (and on ``/healthz``) with :func:`hmac.compare_digest`; the
  token is never logged and a rejected connection never reaches the model.

The model import is lazy (:func:`load_server`), so this module can be imported without torch for its helpers.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import http
import json
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tempovla.policy.config import resolve_speed
from tempovla.policy.transforms import STATE, image_key, observation_inputs, stack_inputs
from tempovla.serve.protocol import MAX_FRAME_BYTES, ProtocolError, error_message, pack, unpack, wire_logger

log = logging.getLogger("tempovla.serve")

#: Longest instruction accepted (characters); the text encoder keeps 32 tokens anyway.
MAX_INSTRUCTION_CHARS = 2000
#: Requests waiting for the model beyond which new ones are answered ``overloaded`` instead of queued without bound.
MAX_QUEUE = 256
#: Largest ``num_steps`` a client may ask for (each Euler step is one expert pass).
MAX_NUM_STEPS = 100
#: Largest ``draw`` a client may ask for (the server replays that many noise draws of the seed's generator).
MAX_DRAW = 100_000


def model_metadata(
    model_cfg: Any, train_cfg: Any, run: str | Path | None = None, checkpoint: str | None = None
) -> dict[str, Any]:
    """What a client needs to know about the served policy (sent on connect and by the health endpoint).

    Args:
        model_cfg: the run's :class:`~tempovla.policy.config.ModelConfig`.
        train_cfg: the run's :class:`~tempovla.policy.config.TrainConfig`.
        run: the run directory (its name only is reported; the server's file system stays private).
        checkpoint: ``<checkpoint>:<sha256 of its weights, 16 hex>`` (what ``tempovla eval`` records of a local run,
            so a resumed evaluation of a served policy refuses another checkpoint).
    """
    return {
        "run": Path(run).name if run is not None else None,
        "checkpoint": checkpoint,
        "layout": train_cfg.layout,
        "training_speeds": list(train_cfg.speeds),
        "horizon": int(model_cfg.horizon),
        "action_dim": int(model_cfg.action_dim),
        "state_dim": int(model_cfg.state_dim),
        # None: the simulator's flat ``state``; a model reading other keys lists [[key, width], ...] (protocol 3)
        "state_keys": _state_keys(model_cfg),
        # the observation naming the model was trained on: tempovla eval builds its simulator to emit it
        "obs_names": getattr(model_cfg, "obs_names", "tempovla"),
        "image_keys": list(model_cfg.image_keys),
        # The side of the square images it was trained on (requests must match); None: any (H, W, 3) size (a
        # state-only policy, a run from before the size was recorded, or a LeRobot policy that resizes inside).
        "image_size": getattr(model_cfg, "image_size", 0) or None,
        "conditioning": model_cfg.conditioning,
        # The one range rule (tempovla.policy.config.resolve_speed), applied here before the model sees a request.
        "speed_range": [float(x) for x in model_cfg.speed_range],
        "out_of_range": model_cfg.out_of_range,
        "num_inference_steps": int(model_cfg.num_inference_steps),
        # None: actions in the world frame; a key: position targets relative to obs[key], which the client adds
        "action_origin": getattr(model_cfg, "action_origin", "") or None,
    }


def _state_keys(model_cfg: Any) -> list[list[Any]] | None:
    """``[[key, width], ...]`` of a model whose state is composed of observation keys (widths: the one key's the
    state's own; several keys' from :data:`tempovla.data.obs_names.KEY_WIDTHS`), None for the flat ``state``."""
    from tempovla.data.obs_names import KEY_WIDTHS

    keys = tuple(getattr(model_cfg, "state_keys", ()) or ())
    if not keys:
        return None
    if len(keys) == 1:
        return [[keys[0], int(model_cfg.state_dim)]]
    unknown = [k for k in keys if k not in KEY_WIDTHS]
    if unknown or sum(KEY_WIDTHS[k] for k in keys) != int(model_cfg.state_dim):
        raise ValueError(
            f"cannot serve a state composed of {', '.join(keys)}: the width of {unknown[0] if unknown else 'them'} "
            f"is not known here (known: {', '.join(KEY_WIDTHS)})"
        )
    return [[k, KEY_WIDTHS[k]] for k in keys]


@dataclass
class _Job:
    """One validated request waiting for the model."""

    state: np.ndarray
    instruction: str
    speed: float
    num_steps: int
    seed: int | None
    images: dict[str, np.ndarray]
    requested_speed: float | None = None
    draw: int = 0
    future: Future = field(default_factory=Future)
    enqueued: float = field(default_factory=time.perf_counter)


class InferenceWorker:
    """The thread that owns the model and serves queued requests in batches.

    Args:
        model: a :class:`~tempovla.policy.model.TempoPolicy` in eval mode.
        max_batch: most requests served by one forward pass (1 = no batching).
        batch_wait_ms: how long to wait for more requests after the first when ``others_waiting()`` says other
            clients are connected.
        others_waiting: called once per batch from the inference thread.
        max_prompt_cache: the bound of the policy's text-encoder cache (49 kB per prompt at 32 tokens), least
            recently used prompts evicted first, so clients sending ever-new instructions (or, with text conditioning,
            ever-new speeds) cannot grow the server's memory without bound. 0 = no limit.
    """

    def __init__(
        self,
        model: Any,
        *,
        max_batch: int = 8,
        max_prompt_cache: int = 256,
        batch_wait_ms: float = 2.0,
        others_waiting: Callable[[], bool] = lambda: False,
    ) -> None:
        if max_batch < 1:
            raise ValueError(f"max_batch must be >= 1, got {max_batch}")
        if not 0 <= batch_wait_ms < 1000:
            raise ValueError(f"batch_wait_ms must be in [0, 1000), got {batch_wait_ms}")
        self.model = model
        self.max_batch = max_batch
        self.batch_wait_s = batch_wait_ms / 1000
        self.others_waiting = others_waiting
        self.max_prompt_cache = max_prompt_cache
        self._queue: queue.Queue[_Job | None] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="tempovla-inference", daemon=True)
        self.batches = 0
        self.served = 0
        self.prompt_cache_evictions = 0

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=10)

    def pending(self) -> int:
        return self._queue.qsize()

    def submit(self, job: _Job) -> Future:
        self._queue.put(job)
        return job.future

    def _run(self) -> None:
        import torch

        while True:
            job = self._queue.get()
            if job is None:
                return
            batch = [job]
            # Closed-loop clients answered by one batch send their next requests together, but the first one to be
            # decoded would otherwise start a batch of 1 and make the rest wait a whole pass. So when other clients
            # are connected, wait up to batch_wait for them; a lone client never waits.
            deadline = time.perf_counter() + (self.batch_wait_s if self.others_waiting() else 0.0)
            while len(batch) < self.max_batch:
                left = deadline - time.perf_counter()
                try:
                    nxt = self._queue.get(timeout=left) if left > 0 else self._queue.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    self._queue.put(None)
                    break
                batch.append(nxt)
            groups: dict[int, list[_Job]] = {}
            for j in batch:  # one forward pass integrates one number of Euler steps
                groups.setdefault(j.num_steps, []).append(j)
            for jobs in groups.values():
                with torch.inference_mode():
                    self._serve(jobs)

    def _serve(self, jobs: list[_Job]) -> None:
        t0 = time.perf_counter()
        try:
            actions = self._forward(jobs)
        except Exception as exc:  # noqa: BLE001 - a request's failure is reported to that request alone
            if len(jobs) == 1:
                self._fail(jobs[0], exc)
                return
            for j in jobs:  # find the culprit: the others must still get their chunks
                self._serve([j])
            return
        infer_ms = (time.perf_counter() - t0) * 1000
        # trim before any reply goes out: a client that has its answer sees the cache already within its bound
        self._trim_prompt_cache()
        self.batches += 1
        for i, j in enumerate(jobs):
            self.served += 1
            timing = {"queue_ms": (t0 - j.enqueued) * 1000, "infer_ms": infer_ms, "batch": len(jobs)}
            j.future.set_result((actions[i], timing))

    def _fail(self, job: _Job, exc: Exception) -> None:
        if isinstance(exc, ValueError):  # the policy's own one-line input errors
            job.future.set_exception(ProtocolError("bad_request", str(exc)))
        else:
            log.exception("inference failed")
            job.future.set_exception(ProtocolError("internal", f"{exc.__class__.__name__}: {exc}"))

    def _forward(self, jobs: list[_Job]) -> np.ndarray:
        import torch

        c = self.model.config
        cameras = tuple(c.image_keys)
        obs = stack_inputs([observation_inputs(cameras, j.instruction)({STATE: j.state, **j.images}) for j in jobs])
        noise = None
        if any(j.seed is not None for j in jobs):
            # Per-request noise from the request's own seed: a seeded chunk does not depend on its batch-mates.
            # With ``draw`` k it is the (k+1)-th (1, H, D) draw of that generator: what a local evaluation reseeded
            # once per episode gives its (k+1)-th chunk, so a served run reproduces a local one episode by episode.
            parts = []
            for j in jobs:
                gen = torch.Generator().manual_seed(j.seed) if j.seed is not None else None
                for _ in range(j.draw if j.seed is not None else 0):
                    torch.randn(1, c.horizon, c.action_dim, generator=gen)
                parts.append(torch.randn(1, c.horizon, c.action_dim, generator=gen)[0])
            noise = torch.stack(parts)
        speed = torch.tensor([j.speed for j in jobs], dtype=torch.float32)
        out = self.model.sample_actions(obs, speed=speed, num_steps=jobs[0].num_steps, noise=noise)
        return out.detach().cpu().numpy().astype(np.float32)

    def _trim_prompt_cache(self) -> None:
        # The bound lives in the policy's text encoder (tempovla.policy.text.TextEncoder, least recently used first);
        # the server only sets it and reports its evictions. Other models (an adapter) may have no text encoder.
        enc = getattr(self.model, "text_encoder", None)
        if enc is not None and hasattr(enc, "max_cache"):
            if enc.max_cache != self.max_prompt_cache:
                enc.max_cache = self.max_prompt_cache
            self.prompt_cache_evictions = enc.evictions


def _check_number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ProtocolError("bad_request", f"{what} must be a number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v):
        raise ProtocolError("bad_request", f"{what} must be finite, got {value!r}")
    return v


def validate_infer(msg: Mapping[str, Any], meta: Mapping[str, Any]) -> _Job:
    """Check an ``infer`` message against the served model; a ``ProtocolError("bad_request")`` names the bad field."""
    obs = msg.get("obs")
    if not isinstance(obs, dict):
        raise ProtocolError("bad_request", "'obs' must be a map with a 'state' array")
    state = obs.get("state")
    if not isinstance(state, np.ndarray) or state.dtype.kind not in "iuf":
        raise ProtocolError("bad_request", "obs 'state' must be a numeric array")
    if state.shape != (meta["state_dim"],):
        raise ProtocolError(
            "bad_request", f"obs 'state' has shape {list(state.shape)}, the model expects [{meta['state_dim']}]"
        )
    if not np.all(np.isfinite(state)):
        raise ProtocolError("bad_request", "obs 'state' holds NaN or inf")
    instruction = msg.get("instruction")
    if not isinstance(instruction, str) or not instruction.strip():
        raise ProtocolError("bad_request", "'instruction' must be a non-empty string")
    if len(instruction) > MAX_INSTRUCTION_CHARS:
        raise ProtocolError(
            "bad_request", f"'instruction' is {len(instruction)} characters, at most {MAX_INSTRUCTION_CHARS}"
        )
    speed = _check_number(msg.get("speed"), "'speed'")
    if speed <= 0:
        raise ProtocolError("bad_request", f"'speed' must be > 0, got {speed!r}")
    requested = speed
    if meta.get("speed_range") is not None:  # the policy's own rule: refused, or clamped and reported in the reply
        try:
            speed = resolve_speed(speed, meta["speed_range"], meta.get("out_of_range", "error"))
        except ValueError as exc:
            raise ProtocolError("bad_request", f"'speed': {exc}") from None
    num_steps = msg.get("num_steps", meta["num_inference_steps"])
    if isinstance(num_steps, bool) or not isinstance(num_steps, int) or not 1 <= num_steps <= MAX_NUM_STEPS:
        raise ProtocolError("bad_request", f"'num_steps' must be an integer in 1..{MAX_NUM_STEPS}, got {num_steps!r}")
    seed = msg.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63):
        raise ProtocolError("bad_request", f"'seed' must be an integer in [0, 2**63), got {seed!r}")
    draw = msg.get("draw", 0)
    if isinstance(draw, bool) or not isinstance(draw, int) or not 0 <= draw <= MAX_DRAW:
        raise ProtocolError("bad_request", f"'draw' must be an integer in 0..{MAX_DRAW}, got {draw!r}")
    if draw and seed is None:
        raise ProtocolError("bad_request", "'draw' needs a 'seed' (it picks a draw of the seed's noise)")
    images = {}
    size = meta.get("image_size")
    want = f"[{size}, {size}, 3]" if size else "[H, W, 3]"
    for key in meta["image_keys"]:
        img = obs.get(image_key(key))
        ok = isinstance(img, np.ndarray) and img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
        if ok and size:
            ok = img.shape[:2] == (size, size)
        if not ok:
            got = f"{img.dtype} {list(img.shape)}" if isinstance(img, np.ndarray) else type(img).__name__
            raise ProtocolError("bad_request", f"obs '{image_key(key)}' must be uint8 {want}, got {got}")
        images[key] = img
    return _Job(
        state.astype(np.float32), instruction, speed, int(num_steps), seed, images, requested_speed=requested, draw=draw
    )


class PolicyServer:
    """Serve one loaded policy on a websocket.

    Args:
        model: the loaded policy (see :func:`load_server` to build one from a run directory).
        metadata: :func:`model_metadata` of it.
        host: interface to bind; loopback by default, since the protocol is not encrypted (put TLS in front for a
            network you do not trust).
        port: TCP port (0 = any free one; read :attr:`port` after :meth:`start`).
        token: an optional bearer token clients must send (``Authorization: Bearer <token>``).
        max_batch: most requests one forward pass serves.
        max_prompt_cache: see :class:`InferenceWorker`.
        batch_wait_ms: with more than one client connected, how long the model waits for more requests to batch
            with the first (a lone client never waits).
    """

    def __init__(
        self,
        model: Any,
        metadata: Mapping[str, Any],
        *,
        host: str = "127.0.0.1",
        port: int = 8765,
        token: str | None = None,
        max_batch: int = 8,
        max_prompt_cache: int = 256,
        batch_wait_ms: float = 2.0,
    ) -> None:
        if not 0 <= int(port) <= 65535:
            raise ValueError(f"port must be in 0..65535, got {port!r}")
        if token is not None and not token:
            raise ValueError("the bearer token is empty (unset the token variable to serve without one)")
        self.metadata = dict(metadata)
        self.host = host
        self.port = int(port)
        self._token = token.encode() if token is not None else None
        self.stats = {"connections": 0, "open_connections": 0, "requests": 0, "errors": 0, "rejected": 0}
        self.worker = InferenceWorker(
            model,
            max_batch=max_batch,
            max_prompt_cache=max_prompt_cache,
            batch_wait_ms=batch_wait_ms,
            others_waiting=lambda: self.stats["open_connections"] > 1,
        )
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._startup_error: BaseException | None = None

    # ------------------------------------------------------------------------------------------------ HTTP side
    def _authorized(self, headers: Any) -> bool:
        if self._token is None:
            return True
        scheme, _, value = str(headers.get("Authorization", "")).partition(" ")
        # compare_digest runs in time independent of where the strings differ (only the length may leak).
        return hmac.compare_digest(value.strip().encode(), self._token) and scheme.lower() == "bearer"

    def _process_request(self, connection: Any, request: Any) -> Any:
        if not self._authorized(request.headers):
            self.stats["rejected"] += 1
            # Log the peer, never the header: the token (right or wrong) must not reach a log file.
            log.warning("rejected a connection from %s: missing or wrong bearer token", _peer(connection))
            return self._json_response(
                connection, http.HTTPStatus.UNAUTHORIZED, error_message("unauthorized", "missing or wrong bearer token")
            )
        if request.path.split("?")[0] == "/healthz":
            return self._json_response(connection, http.HTTPStatus.OK, self.health())
        return None  # go on with the websocket handshake

    @staticmethod
    def _json_response(connection: Any, status: http.HTTPStatus, body: Mapping[str, Any]) -> Any:
        response = connection.respond(status, json.dumps(body) + "\n")
        response.headers["Content-Type"] = "application/json"
        return response

    def health(self) -> dict[str, Any]:
        """``ok``, the model metadata and counters (JSON-ready)."""
        stats = {
            **self.stats,
            "queued": self.worker.pending(),
            "batches": self.worker.batches,
            "served": self.worker.served,
            "prompt_cache_evictions": self.worker.prompt_cache_evictions,
        }
        return {"ok": True, "model": self.metadata, "stats": stats}

    # ----------------------------------------------------------------------------------------- websocket side
    async def _handle(self, ws: Any) -> None:
        from websockets.exceptions import ConnectionClosed

        from tempovla import __version__

        self.stats["connections"] += 1
        self.stats["open_connections"] += 1
        try:
            await ws.send(pack({"type": "metadata", "model": self.metadata, "server": f"tempovla {__version__}"}))
            async for frame in ws:
                await ws.send(pack(await self._answer(frame)))
        except ConnectionClosed:
            pass  # the client went away (killed, restarted, network): nothing to answer, nobody else affected
        finally:
            self.stats["open_connections"] -= 1

    async def _answer(self, frame: bytes | str) -> dict[str, Any]:
        request_id = None
        try:
            msg = unpack(frame)
            request_id = msg.get("id")
            if msg["type"] == "health":
                return {"type": "health", "id": request_id, **self.health()}
            if msg["type"] != "infer":
                raise ProtocolError("bad_request", f"unknown message type {msg['type']!r} (expected infer or health)")
            self.stats["requests"] += 1
            job = validate_infer(msg, self.metadata)
            if self.worker.pending() >= MAX_QUEUE:
                raise ProtocolError("overloaded", f"{MAX_QUEUE} requests are already waiting; retry later")
            actions, timing = await asyncio.wrap_future(self.worker.submit(job))
            return {
                "type": "actions",
                "id": request_id,
                "actions": actions,
                "speed": job.speed,
                "requested_speed": job.requested_speed,
                "clamped": job.speed != job.requested_speed,
                "timing": timing,
            }
        except ProtocolError as exc:
            self.stats["errors"] += 1
            return error_message(exc.code, str(exc), request_id if _plain_id(request_id) else None)
        except Exception as exc:  # a bug on one request must not close the connection or stop the server
            log.exception("unexpected error answering a request")
            self.stats["errors"] += 1
            return error_message(
                "internal", f"{exc.__class__.__name__}: {exc}", request_id if _plain_id(request_id) else None
            )

    # ------------------------------------------------------------------------------------------------ lifecycle
    async def serve_async(self, stop: asyncio.Event | None = None) -> None:
        """Serve until ``stop`` is set (or forever)."""
        from websockets.asyncio.server import serve

        self._stop = stop or asyncio.Event()
        self.worker.start()
        try:
            async with serve(
                self._handle,
                self.host,
                self.port,
                process_request=self._process_request,
                max_size=MAX_FRAME_BYTES,
                compression=None,  # numpy payloads barely compress; deflate would only add latency
                ping_interval=20,
                ping_timeout=20,
                logger=wire_logger("tempovla.serve.websockets"),
            ) as server:
                self.port = server.sockets[0].getsockname()[1]
                log.info(
                    "serving %s on ws://%s:%d (auth: %s)",
                    self.metadata.get("run"),
                    self.host,
                    self.port,
                    "bearer token" if self._token else "none",
                )
                self._ready.set()
                await self._stop.wait()
        finally:
            self.worker.stop()

    def start(self, timeout: float = 30.0) -> PolicyServer:
        """Serve from a background thread (tests, benchmarks, notebooks); returns once the port is bound."""

        def run() -> None:
            self._loop = asyncio.new_event_loop()
            try:
                self._loop.run_until_complete(self.serve_async())
            except BaseException as exc:  # noqa: BLE001 - reported to the starting thread below
                self._startup_error = exc
                self._ready.set()
            finally:
                self._loop.close()

        self._thread = threading.Thread(target=run, name="tempovla-serve", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise RuntimeError(f"the server did not start within {timeout} s")
        if self._startup_error is not None:
            raise self._startup_error
        return self

    def stop(self) -> None:
        """Stop a server started with :meth:`start` (open connections are closed)."""
        if self._loop is not None and self._stop is not None and not self._loop.is_closed():
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(timeout=15)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"


def _plain_id(value: Any) -> bool:
    return value is None or (isinstance(value, int | str) and not isinstance(value, bool) and len(str(value)) <= 64)


def _peer(connection: Any) -> str:
    try:
        host, port = connection.remote_address[:2]
        return f"{host}:{port}"
    except Exception:  # noqa: BLE001 - a peer address is only for the log line
        return "unknown peer"


def load_server(run: str | Path, *, step: int | None = None, device: str = "cpu", **kwargs: Any) -> PolicyServer:
    """Load a run's checkpoint once and build its :class:`PolicyServer` (``kwargs`` go to the server)."""
    from tempovla.policy.train import checkpoints, load_policy, run_config

    run = Path(run)
    if not run.is_dir():
        raise ValueError(f"run directory {str(run)!r} does not exist")
    model_cfg, train_cfg = run_config(run)
    if model_cfg.history_lag:
        # the wire carries one observation per chunk; the past state would have to travel with it
        raise ValueError(
            f"run {str(run)!r} sees the state of {model_cfg.history_lag} steps ago (history_lag), which tempovla "
            "serve does not carry yet: evaluate it locally (tempovla eval --run NAME=RUN)"
        )
    model = load_policy(run, step=step, device=device)
    ckpts = checkpoints(run)
    chosen = [c for c in ckpts if step is None or c.name == f"step_{step:06d}"]
    fingerprint = _fingerprint(chosen[-1]) if chosen else None
    server = PolicyServer(model, model_metadata(model.config, train_cfg, run, fingerprint), **kwargs)
    _warm_up(server)
    return server


def _fingerprint(checkpoint: Path) -> str:
    """``<checkpoint>:<fingerprint of its weights>``, as ``tempovla.eval.episodes_log.checkpoint_fingerprint``."""
    from tempovla.common import weights_fingerprint

    return f"{checkpoint.name}:{weights_fingerprint(checkpoint / 'model.safetensors')}"


def _warm_up(server: PolicyServer) -> None:
    """One forward pass at load time, so the first client does not pay for lazy loads (text encoder, kernels)."""
    import torch

    m = server.metadata
    side = m["image_size"] or 128
    images = {k: np.zeros((side, side, 3), np.uint8) for k in m["image_keys"]}
    job = _Job(np.zeros(m["state_dim"], np.float32), "warm up", float(m["training_speeds"][0]), 1, 0, images)
    with torch.inference_mode():
        server.worker._forward([job])
