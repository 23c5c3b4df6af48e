"""The wire format of ``tempovla serve``: msgpack maps in binary websocket frames, numpy arrays as typed byte strings.

Imports numpy and msgpack only, so the robot-side client can use it without torch, a simulator or tempovla. This is
the one copy: the server (``tempovla.serve.server``) imports it too, and ``docs/serve.md`` is the contract of both.

Every message is a msgpack map with ``"v"`` (:data:`PROTOCOL_VERSION`) and ``"type"``. A numpy array travels as the map
``{"__nd__": 1, "dtype": "<f4", "shape": [10, 8], "data": <bytes>}`` (little-endian, C order); only boolean, integer,
unsigned and float dtypes are accepted, so a frame can never ask the peer to build a Python object.

========================  ==============================================================================================
client -> server          fields
========================  ==============================================================================================
``infer``                 ``id`` (int, echoed), ``obs`` (``state`` (S,) float, ``images/<key>`` (H, W, 3) uint8),
                          ``instruction`` (str), ``speed`` (float > 0), optional ``num_steps`` (int), ``seed`` (int:
                          the flow's starting noise, for reproducible chunks), ``draw`` (int >= 0, with ``seed``: the
                          noise is the seed generator's (draw+1)-th chunk-sized draw; default 0)
``health``                ``id``
========================  ==============================================================================================

========================  ==============================================================================================
server -> client          fields
========================  ==============================================================================================
``metadata``              sent once on connect: ``model`` (:func:`model_metadata`), ``server`` (tempovla version)
``actions``               ``id``, ``actions`` (H, D) float32, ``speed`` (served), ``requested_speed``, ``clamped``
                          (the policy's range rule clamped the speed), ``timing`` (``queue_ms``, ``infer_ms``,
                          ``batch``: requests served by the same forward pass)
``health``                ``id``, ``ok``, ``model``, ``stats`` (requests, errors, connections)
``error``                 ``id`` (or None when the frame could not be read), ``code`` (:data:`ERROR_CODES`),
                          ``message`` (one line); the connection stays open
========================  ==============================================================================================

A version mismatch is an ``error`` with code ``bad_version``, never a guess: the version is bumped whenever a field
changes meaning.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

import msgpack
import numpy as np

__all__ = [
    "ERROR_CODES",
    "MAX_FRAME_BYTES",
    "PROTOCOL_VERSION",
    "ProtocolError",
    "RemoteError",
    "error_message",
    "infer_request",
    "pack",
    "unpack",
    "wire_logger",
]

#: Bumped whenever a message field is added, removed or changes meaning (2: ``requested_speed`` and ``clamped`` in
#: ``actions``, ``draw`` in ``infer``, ``speed_range`` / ``out_of_range`` / ``checkpoint`` in the model metadata;
#: 3: ``state_keys`` in the model metadata, the observation keys ``state`` is composed of when not null).
PROTOCOL_VERSION = 3
#: Structured error codes a server answers with.
ERROR_CODES = ("bad_frame", "bad_version", "bad_request", "unauthorized", "internal", "overloaded")
#: dtype kinds allowed on the wire: bool, signed, unsigned, float. No object, string or void arrays.
_ALLOWED_KINDS = frozenset("biuf")
#: The largest frame either side accepts (a 4-camera 256x256 observation is about 0.8 MB).
MAX_FRAME_BYTES = 16 * 1024 * 1024


class ProtocolError(ValueError):
    """A frame or message that does not follow the protocol; ``code`` is one of :data:`ERROR_CODES`."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


class RemoteError(RuntimeError):
    """The server answered a request with an ``error`` message."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.remote_message = message


class _RedactAuthorization(logging.Filter):
    """Blanks the value of an ``Authorization`` header in websockets' DEBUG records (it logs every header line)."""

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            text = record.getMessage()
        except Exception:  # noqa: BLE001 - a malformed record is not ours to fix; let it through unchanged
            return True
        if "authorization" in text.lower():
            head = text[: text.lower().index("authorization") + len("authorization")]
            record.msg, record.args = f"{head}: [redacted]", None
        return True


def wire_logger(name: str) -> logging.Logger:
    """The logger handed to websockets: the bearer token never reaches a log, even at DEBUG level."""
    logger = logging.getLogger(name)
    if not any(isinstance(f, _RedactAuthorization) for f in logger.filters):
        logger.addFilter(_RedactAuthorization())
    return logger


def _encode_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in _ALLOWED_KINDS:
            raise TypeError(f"cannot send a numpy array of dtype {obj.dtype} (allowed: bool, int, uint, float)")
        arr = np.ascontiguousarray(obj, dtype=obj.dtype.newbyteorder("<"))
        return {"__nd__": 1, "dtype": arr.dtype.str, "shape": list(arr.shape), "data": arr.tobytes()}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"cannot encode {type(obj).__name__} in a tempovla frame")


def _decode_hook(obj: dict) -> Any:
    if obj.get("__nd__") != 1:
        return obj
    try:
        dtype = np.dtype(obj["dtype"])
        shape = tuple(int(n) for n in obj["shape"])
        data = obj["data"]
    except (KeyError, TypeError, ValueError) as exc:
        raise ProtocolError("bad_frame", f"malformed array field ({exc.__class__.__name__}: {exc})") from None
    if dtype.kind not in _ALLOWED_KINDS or dtype.hasobject:
        raise ProtocolError("bad_frame", f"array dtype {obj['dtype']!r} is not allowed (bool, int, uint, float only)")
    if not isinstance(data, bytes) or any(n < 0 for n in shape):
        raise ProtocolError("bad_frame", "array data must be bytes and its shape non-negative")
    expected = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if expected != len(data):
        raise ProtocolError(
            "bad_frame", f"array of shape {list(shape)} {dtype.str} needs {expected} bytes, got {len(data)}"
        )
    # frombuffer shares the frame's memory and is read-only; copy so callers may modify what they receive.
    return np.frombuffer(data, dtype=dtype).reshape(shape).copy()


def pack(message: Mapping[str, Any]) -> bytes:
    """Encode one message (adds ``"v"``); numpy arrays and scalars are converted, anything unknown is a TypeError."""
    return msgpack.packb({"v": PROTOCOL_VERSION, **message}, default=_encode_default, use_bin_type=True)


def unpack(frame: bytes | str) -> dict[str, Any]:
    """Decode and check one frame: a msgpack map of the current version with a string ``type``.

    Raises:
        ProtocolError: ``bad_frame`` for a text frame, garbage or a non-map; ``bad_version`` for another version.
    """
    if isinstance(frame, str):
        raise ProtocolError("bad_frame", "expected a binary msgpack frame, got a text frame")
    try:
        msg = msgpack.unpackb(frame, object_hook=_decode_hook, raw=False, strict_map_key=True)
    except ProtocolError:
        raise
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage input
        raise ProtocolError("bad_frame", f"not a msgpack frame ({exc.__class__.__name__})") from None
    if not isinstance(msg, dict):
        raise ProtocolError("bad_frame", f"a frame must be a msgpack map, got {type(msg).__name__}")
    if msg.get("v") != PROTOCOL_VERSION:
        raise ProtocolError("bad_version", f"protocol version {msg.get('v')!r}, this peer speaks {PROTOCOL_VERSION}")
    if not isinstance(msg.get("type"), str):
        raise ProtocolError("bad_frame", "a message needs a string 'type'")
    return msg


def error_message(code: str, message: str, request_id: Any = None) -> dict[str, Any]:
    """An ``error`` message; the text is cut to one line of at most 300 characters."""
    assert code in ERROR_CODES, code
    line = " ".join(str(message).split())[:300]
    return {"type": "error", "id": request_id, "code": code, "message": line}


def infer_request(
    request_id: int,
    obs: Mapping[str, Any],
    instruction: str,
    speed: float,
    *,
    num_steps: int | None = None,
    seed: int | None = None,
    draw: int | None = None,
) -> dict[str, Any]:
    """An ``infer`` message. ``obs`` keeps only ``state`` and ``images/*`` keys (other keys never leave the robot)."""
    body: dict[str, Any] = {
        "type": "infer",
        "id": int(request_id),
        "obs": {k: np.asarray(v) for k, v in obs.items() if k == "state" or k.startswith("images/")},
        "instruction": str(instruction),
        "speed": float(speed),
    }
    if num_steps is not None:
        body["num_steps"] = int(num_steps)
    if seed is not None:
        body["seed"] = int(seed)
    if draw:
        body["draw"] = int(draw)
    return body
