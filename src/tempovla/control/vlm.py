"""A VLM speed scheduler over any OpenAI-compatible chat-completions API (the paper's dynamic speed control).

Every ``every`` chunks (the paper: 2, with GPT-4o) the scheduler sends the current camera image(s), the instruction,
the allowed speeds (spelled as the text prefix spells them, :func:`tempovla.common.format_speed`) and the recent
speed history, and asks for the speed of the next chunks. The answer must name exactly one allowed speed: a bare
number, JSON with a ``speed`` field, or a sentence with one number (:func:`parse_speed_answer`). On a timeout, an HTTP
or connection error, a refusal or an answer that is ambiguous or names a speed not allowed, the rollout goes on at
``fallback`` and the fault is counted in :meth:`VLMScheduler.stats`.

Synchronous mode blocks the rollout at the chunk boundary for the answer (bounded by ``timeout``), as the paper does.
Asynchronous mode (beyond the paper, its Future Directions) sends the request in a background thread and applies the
answer from the first chunk boundary after it arrives, so the rollout never waits.

The API key is read from the environment variable named by ``api_key_env`` at request time; it is never stored in the
scheduler's fields, printed, logged or put in an error message. Only the standard library is used.
"""

from __future__ import annotations

import base64
import json
import math
import os
import re
import socket
import struct
import time
import urllib.error
import urllib.request
import zlib
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from tempovla.common import format_speed
from tempovla.control.context import ChunkContext

DEFAULT_ALLOWED = (0.75, 1.0, 1.25, 1.5)
FAULT_KINDS = ("timeout", "http_error", "connection_error", "refusal", "garbage")


class VLMFault(Exception):
    """A failed scheduling request; ``kind`` is one of :data:`FAULT_KINDS`."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


def default_prompt() -> str:
    """The shipped prompt template (``tempovla/control/prompts/vlm_speed.txt``); copy and edit it, then pass
    ``prompt_file``. Placeholders: ``{instruction}``, ``{allowed}``, ``{history}``, ``{step}``, ``{state}``."""
    return (resources.files("tempovla.control") / "prompts" / "vlm_speed.txt").read_text()


#: A number as a model writes it: ``1``, ``1.25``, ``.5``, ``-1`` (a sign is kept, so ``0.75-1.25`` is two numbers),
#: optionally followed by ``x`` (``1.5x``); not a digit inside a word (``gpt-4o``, ``3D``, ``x2``).
_NUMBER = re.compile(r"(?<![\w.])([-+]?(?:\d+(?:\.\d+)?|\.\d+))(?:\s?[xX×])?(?![\w.]*\d|[^\W\d])")
#: A markdown code fence around an answer (```json ... ```).
_FENCE = re.compile(r"\A```[A-Za-z]*\s*(.*?)\s*```\Z", re.DOTALL)


def parse_speed_answer(text: str | None, allowed: tuple[float, ...]) -> float:
    """The speed in a model's answer, when the answer names exactly one, and it is one of ``allowed``.

    Accepted shapes (a markdown code fence around any of them is fine):

    * a bare number: ``1.25``, ``1.25x``, ``"1.25"``;
    * JSON with a ``speed`` field (any case), among other fields or alone: ``{"phase": "transit", "speed": 1.5}``
      (what a ``response_format`` structured output returns), ``{"Speed": "1.5x"}``; or a JSON object with one field;
    * a sentence naming one speed: ``"Phase: free-space transit. Speed: 1.5x"``.

    Refused as :class:`VLMFault` ``garbage``, because the answer is ambiguous or wrong: two different numbers in a
    sentence (``"1.25 or maybe 1.5"``, ``"1.5x is too fast, use 1"``: a sentence's other numbers count too, so an
    answer that reasons about steps or positions should put its speed in a JSON ``speed`` field), JSON with several
    fields and no ``speed``, a speed not allowed, no number. An empty answer is a ``refusal``.
    """
    if text is None or not text.strip():
        raise VLMFault("refusal", "empty answer")
    body = text.strip()
    fenced = _FENCE.match(body)
    if fenced:
        body = fenced.group(1)
    try:
        parsed = json.loads(body)
    except (json.JSONDecodeError, ValueError):
        parsed = body
    value = _speed_value(parsed, text)
    spelled = format_speed(value) if value > 0 and math.isfinite(value) else None
    for a in allowed:
        # the prompt spells 1.33333 as "1.3333": an answer that repeats a spelling means that speed
        if math.isclose(value, a, rel_tol=0, abs_tol=1e-9) or spelled == format_speed(a):
            return a
    raise VLMFault("garbage", f"speed {value:g} is not one of the allowed {', '.join(map(format_speed, allowed))}")


def _speed_value(parsed: object, text: str) -> float:
    """The one number an answer (its JSON value, or its text) names; :class:`VLMFault` when it names none or several."""
    if isinstance(parsed, dict):
        speed_keys = [k for k in parsed if isinstance(k, str) and k.strip().lower() == "speed"]
        if len(speed_keys) == 1:
            return _speed_value(parsed[speed_keys[0]], text)
        if len(parsed) == 1:
            return _speed_value(next(iter(parsed.values())), text)
        raise VLMFault("garbage", f"JSON answer without a 'speed' field: {text[:80]!r}")
    if isinstance(parsed, int | float) and not isinstance(parsed, bool):
        return float(parsed)
    if isinstance(parsed, str):
        values = {float(m) for m in _NUMBER.findall(parsed)}
        if len(values) == 1:
            return values.pop()
        what = "no speed" if not values else f"{len(values)} different numbers"
        raise VLMFault("garbage", f"{what} in the answer, expected one: {text[:80]!r}")
    raise VLMFault("garbage", f"not a speed: {text[:80]!r}")


def encode_png(image: np.ndarray) -> bytes:
    """A ``(H, W, 3)`` uint8 image as PNG bytes (stdlib zlib only)."""
    img = np.ascontiguousarray(image, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got shape {img.shape}")
    h, w, _ = img.shape
    raw = b"".join(b"\x00" + img[y].tobytes() for y in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")


@dataclass
class VLMScheduler:
    """Ask an OpenAI-compatible chat model for the speed of the next chunks.

    Args:
        base_url: API root, e.g. ``http://127.0.0.1:8080/v1`` (default: ``$TEMPOVLA_VLM_BASE_URL`` or
            ``$OPENAI_BASE_URL`` or ``https://api.openai.com/v1``).
        model: model name (default ``$TEMPOVLA_VLM_MODEL`` or ``gpt-4o``).
        api_key_env: name of the environment variable holding the key (sent as a bearer token when set).
        allowed: the speeds the model may choose.
        every: ask every this many chunks (the paper: 2).
        timeout: seconds to wait for an answer before counting a timeout.
        fallback: speed used before the first answer and after every fault.
        asynchronous: never block the rollout; apply answers at the next chunk boundary after they arrive.
        prompt_file: an edited copy of :func:`default_prompt`.
        image_keys: observation keys of the camera images to send (skipped when absent); the default is the
            upright scene view every observation naming carries (``tempovla.data.obs_names.SCENE_VIEW``).
        constrain: ``"none"``, or ``"grammar"`` to send a llama.cpp grammar restricting the answer to ``allowed``.
        history_length: how many recent chunk speeds the prompt shows.
    """

    base_url: str | None = None
    model: str | None = None
    api_key_env: str = "OPENAI_API_KEY"
    allowed: tuple[float, ...] = DEFAULT_ALLOWED
    every: int = 2
    timeout: float = 10.0
    fallback: float = 1.0
    asynchronous: bool = False
    prompt_file: str | os.PathLike | None = None
    image_keys: tuple[str, ...] = ("view/agentview",)
    constrain: str = "none"
    history_length: int = 6
    max_tokens: int = 8
    name: str = "vlm"
    _current: float = field(default=0.0, init=False, repr=False)
    _pending: Future | None = field(default=None, init=False, repr=False)
    _pool: ThreadPoolExecutor | None = field(default=None, init=False, repr=False)
    _stats: dict = field(default_factory=dict, init=False, repr=False)
    _template: str = field(default="", init=False, repr=False)

    def __post_init__(self) -> None:
        self.base_url = (
            self.base_url
            or os.environ.get("TEMPOVLA_VLM_BASE_URL")
            or os.environ.get("OPENAI_BASE_URL")
            or "https://api.openai.com/v1"
        ).rstrip("/")
        self.model = self.model or os.environ.get("TEMPOVLA_VLM_MODEL") or "gpt-4o"
        self.allowed = tuple(float(a) for a in self.allowed)
        if not self.allowed or any(not (a > 0 and math.isfinite(a)) for a in self.allowed):
            raise ValueError(f"allowed speeds must be positive and finite, got {self.allowed}")
        spellings = [format_speed(a) for a in self.allowed]
        for i, text in enumerate(spellings):
            if text in spellings[:i]:
                other = self.allowed[spellings.index(text)]
                raise ValueError(
                    f"allowed speeds {other!r} and {self.allowed[i]!r} are both {text!r} in the prompt; give distinct "
                    "speeds (4 decimals at most)"
                )
        if self.every < 1:
            raise ValueError(f"every must be >= 1 chunk, got {self.every}")
        if not self.timeout > 0:
            raise ValueError(f"timeout must be > 0 seconds, got {self.timeout}")
        if self.constrain not in ("none", "grammar"):
            raise ValueError(f"constrain must be 'none' or 'grammar', got {self.constrain!r}")
        if self.prompt_file is not None:
            path = Path(self.prompt_file)
            if not path.is_file():
                raise ValueError(f"prompt file {str(path)!r} does not exist")
            self._template = path.read_text()
        else:
            self._template = default_prompt()
        # a broken edited prompt fails here, not as a fault per request (values typed as prompt() has them)
        try:
            self._template.format(instruction="", allowed="", history="", step=0, state="")
        except (KeyError, IndexError, ValueError) as exc:
            raise ValueError(
                f"prompt template {str(self.prompt_file or 'vlm_speed.txt')!r} does not format: {exc!r} "
                "(placeholders: {instruction} {allowed} {history} {step} {state}; write a literal brace as {{ or }})"
            ) from None
        self.reset()

    # ------------------------------------------------------------------------------------------------ Scheduler API
    def min_speed(self) -> float:
        return min(*self.allowed, self.fallback)

    def reset(self) -> None:
        """Start a new episode: fallback speed, no request in flight, fresh counters."""
        if self._pending is not None:
            self._pending.cancel()
        self._pending = None
        self._current = self.fallback
        self._stats = {
            "requests": 0,
            "answers": 0,
            "faults": dict.fromkeys(FAULT_KINDS, 0),
            "latency_s": [],
            "blocked_s": 0.0,
            "decisions": [],
        }

    def speed(self, ctx: ChunkContext) -> float:
        if self.asynchronous:
            if self._pending is not None and self._pending.done():
                self._absorb(self._pending)
                self._pending = None
            if self._pending is None and ctx.chunk % self.every == 0:
                if self._pool is None:
                    self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tempovla-vlm")
                body = self.request_body(ctx)
                self._stats["requests"] += 1
                self._pending = self._pool.submit(self._timed_call, body)
            return self._current
        if ctx.chunk % self.every == 0:
            self._stats["requests"] += 1
            t0 = time.perf_counter()
            fut: Future = Future()
            try:
                fut.set_result(self._timed_call(self.request_body(ctx)))
            except Exception as exc:  # noqa: BLE001 - every failure becomes a counted fault, never a crash
                fut.set_exception(exc)
            self._stats["blocked_s"] += time.perf_counter() - t0
            self._absorb(fut)
        return self._current

    def stats(self) -> dict:
        lat = self._stats["latency_s"]
        return {
            "requests": self._stats["requests"],
            "answers": self._stats["answers"],
            "faults": dict(self._stats["faults"]),
            "fault_count": sum(self._stats["faults"].values()),
            "mean_latency_s": float(np.mean(lat)) if lat else None,
            "max_latency_s": float(np.max(lat)) if lat else None,
            "blocked_s": self._stats["blocked_s"],
            "decisions": list(self._stats["decisions"]),
            "asynchronous": self.asynchronous,
        }

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    # ------------------------------------------------------------------------------------------------------ request
    def prompt(self, ctx: ChunkContext) -> str:
        history = ctx.history[-self.history_length :]
        state = ""
        if "robot0_eef_pos" in ctx.obs:
            eef = np.asarray(ctx.obs["robot0_eef_pos"], dtype=float)
            state = f"End-effector position (m): {np.array2string(eef, precision=3)}\n"
        return self._template.format(
            instruction=ctx.instruction,
            allowed=", ".join(map(format_speed, self.allowed)),
            history=", ".join(map(format_speed, history)) if history else "none yet",
            step=ctx.step,
            state=state,
        )

    def request_body(self, ctx: ChunkContext) -> dict:
        text = self.prompt(ctx)
        images = [ctx.obs[k] for k in self.image_keys if k in ctx.obs]
        if images:
            content: str | list = [{"type": "text", "text": text}] + [
                {
                    "type": "image_url",
                    "image_url": {"url": "data:image/png;base64," + base64.b64encode(encode_png(img)).decode()},
                }
                for img in images
            ]
        else:
            content = text
        body = {
            "model": self.model,
            "messages": [{"role": "user", "content": content}],
            "max_tokens": self.max_tokens,
            "temperature": 0.0,
        }
        if self.constrain == "grammar":
            body["grammar"] = "root ::= " + " | ".join(f'"{format_speed(a)}"' for a in self.allowed)
        return body

    def _timed_call(self, body: dict) -> tuple[float, float]:
        t0 = time.perf_counter()
        value = self.call(body)
        return value, time.perf_counter() - t0

    def call(self, body: dict) -> float:
        """POST one chat-completions request and parse the answer; raises :class:`VLMFault`."""
        headers = {"Content-Type": "application/json"}
        key = os.environ.get(self.api_key_env)
        if key:
            headers["Authorization"] = f"Bearer {key}"
        req = urllib.request.Request(
            f"{self.base_url}/chat/completions", data=json.dumps(body).encode(), headers=headers, method="POST"
        )
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as resp:
                payload = resp.read()
        except urllib.error.HTTPError as exc:
            raise VLMFault("http_error", f"HTTP {exc.code} from {self.base_url}") from None
        except TimeoutError:
            raise VLMFault("timeout", f"no answer within {self.timeout:g} s") from None
        except urllib.error.URLError as exc:
            if isinstance(exc.reason, TimeoutError | socket.timeout):
                raise VLMFault("timeout", f"no answer within {self.timeout:g} s") from None
            raise VLMFault("connection_error", f"{self.base_url}: {exc.reason}") from None
        except (ConnectionError, OSError) as exc:
            raise VLMFault("connection_error", f"{self.base_url}: {exc.__class__.__name__}") from None
        try:
            data = json.loads(payload)
            choice = data["choices"][0]
            message = choice.get("message") or {}
        except (json.JSONDecodeError, KeyError, IndexError, TypeError, AttributeError):
            raise VLMFault("garbage", "response is not a chat completion") from None
        if message.get("refusal") or choice.get("finish_reason") == "content_filter":
            raise VLMFault("refusal", "the model refused")
        return parse_speed_answer(message.get("content"), self.allowed)

    def _absorb(self, fut: Future) -> None:
        try:
            value, latency = fut.result()
        except VLMFault as fault:
            self._stats["faults"][fault.kind] += 1
            self._current = self.fallback
            self._stats["decisions"].append(None)
            return
        except Exception:  # noqa: BLE001 - an unexpected client bug is still only a fault for the rollout
            self._stats["faults"]["connection_error"] += 1
            self._current = self.fallback
            self._stats["decisions"].append(None)
            return
        self._stats["answers"] += 1
        self._stats["latency_s"].append(latency)
        self._stats["decisions"].append(value)
        self._current = value
