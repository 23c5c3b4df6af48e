"""Helpers written once for the whole package: speeds (check, parse, spell), "did you mean" hints, atomic writes
(and the reading of on/off environment variables).

Standard library only, so every stage (the numpy-only re-timing core, the CLI before any heavy import, the robot-side
client) can use it and ``import tempovla.common`` stays fast.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

# ------------------------------------------------------------------------------------------------------------ speeds


def check_speed(speed: Any, what: str = "speed") -> float:
    """``speed`` as a float, or a one-line ``ValueError`` naming it when it is not a finite number > 0.

    The one speed check of the library: re-timing, policies and schedulers use it. The robot-side client
    (``tempovla_client``, its own distribution, which cannot import tempovla) keeps a copy with the same messages.
    """
    try:
        value = float(speed)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number, got {speed!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{what} must be a positive finite number, got {speed!r}")
    return value


def parse_speeds(text: str | Iterable[float | str]) -> tuple[float, ...]:
    """``"0.5,0.75,1"`` (or a sequence of numbers) -> ``(0.5, 0.75, 1.0)``, in the order given.

    Every entry must be a finite number > 0 and appear once (``"1,1.0"`` is an error naming the repeat); empty entries
    (``"0.5,1,"``) are skipped. A caller that wants a sorted set sorts the result itself.
    """
    items = [t.strip() for t in text.split(",") if t.strip()] if isinstance(text, str) else list(text)
    if not items:
        raise ValueError(f"no speeds given in {text!r}")
    first: dict[float, Any] = {}
    for item in items:
        try:
            value = check_speed(item)
        except ValueError:
            raise ValueError(f"speed {item!r} in {text!r} is not a finite number > 0") from None
        if value in first:
            raise ValueError(f"speed {item!r} in {text!r} repeats {first[value]!r}; give each speed once")
        first[value] = item
    return tuple(first)


def format_speed(speed: float) -> str:
    """The canonical spelling of a speed: ``0.75``, ``1``, ``1.25``, ``1.5`` (no trailing zeros).

    The one spelling of the text-prefix prompt, the VLM prompt, scheduler and condition names and tables. Rounded to 4
    decimals first, so ``0.7500000001`` and ``0.75`` give the same prompt (and the same cached text features); a
    trained text-prefix policy has seen exactly these spellings, so the rule must not change.
    """
    s = check_speed(speed)
    return f"{round(s, 4):.4f}".rstrip("0").rstrip(".")


# ------------------------------------------------------------------------------------------------------------- names


def check_at_least(config: Any, **minimums: int) -> None:
    """Each named field of ``config`` is at least its minimum (a None field is not set, and passes): the first that
    is not is a one-line ``ValueError``, ``"<field> must be >= <minimum>, got <value>"``."""
    for name, minimum in minimums.items():
        value = getattr(config, name)
        if value is not None and value < minimum:
            raise ValueError(f"{name} must be >= {minimum}, got {value}")


def config_from_args(cls: type, args: Any, **given: Any) -> Any:
    """A frozen dataclass config from a parsed command line: each field from the argparse attribute of the same name
    where the command has one, ``given`` (values the command converts or renames) over them, the rest the defaults."""
    import dataclasses

    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(given) - names)
    if unknown:
        raise TypeError(f"{cls.__name__} has no field {unknown[0]!r}")
    taken = {n: getattr(args, n) for n in names if hasattr(args, n) and n not in given}
    return cls(**taken, **given)


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """``" (did you mean 'libero'?)"`` for the closest of ``choices`` (difflib), or ``""`` when none is close."""
    import difflib  # only on an error path: not paid at import

    close = difflib.get_close_matches(name, list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def unknown_choice(value: str, choices: Iterable[str], what: str) -> ValueError:
    """A one-line ``ValueError`` for an unknown name: ``unknown <what> 'x' (did you mean 'y'?); expected one of ...``"""
    choices = list(choices)
    return ValueError(f"unknown {what} {value!r}{did_you_mean(value, choices)}; expected one of {', '.join(choices)}")


# ------------------------------------------------------------------------------------------------------- environment


def env_flag(name: str) -> bool:
    """Whether the environment variable ``name`` is set to anything but empty or ``0``."""
    return os.environ.get(name, "").strip() not in ("", "0")


# ------------------------------------------------------------------------------------------------------ atomic files


@contextmanager
def atomic_path(path: str | os.PathLike, *, keep_suffix: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block ends, move it onto ``path`` with ``os.replace``.

    Readers see the old file or the whole new one, never a torn one. If the block raises, the temporary (a file or a
    folder) is removed and ``path`` is left as it was. The parent folder is created when missing. ``keep_suffix``
    ends the temporary's name with ``path``'s suffix, for writers that choose the format by it (ffmpeg's mp4).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # pid and a random tag: two processes (or threads) writing the same file never share a temporary
    tag = f"{os.getpid()}.{os.urandom(4).hex()}"
    name = f".{path.stem}.{tag}.tmp{path.suffix}" if keep_suffix else f".{path.name}.{tag}.tmp"
    tmp = path.with_name(name)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        if tmp.is_dir() and not tmp.is_symlink():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`); returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_path`); returns the path."""
    return write_bytes_atomic(path, text.encode())


def json_default(obj: Any) -> Any:
    """``json.dumps``'s ``default``: numpy scalars and arrays as Python values and lists, paths as strings."""
    np = sys.modules.get("numpy")  # not imported here: without numpy loaded, no value can be a numpy one
    if np is not None and isinstance(obj, np.generic):
        return obj.item()
    if np is not None and isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def write_json_atomic(path: str | os.PathLike, obj: Any, *, indent: int = 1, sort_keys: bool = False) -> Path:
    """Write ``obj`` as JSON (numpy values and paths converted, a final newline) to ``path`` atomically."""
    text = json.dumps(obj, indent=indent, sort_keys=sort_keys, default=json_default) + "\n"
    return write_text_atomic(path, text)


def weights_fingerprint(path: str | os.PathLike) -> str:
    """16 hex digits of sha256 over a safetensors file's tensors (name, dtype, shape, bytes) in name order.

    The file's own bytes are not a fingerprint: its JSON header may list the same tensors in another order from one
    writing process to the next. Reads the format directly (an 8-byte little-endian header length, the header, the
    data), so it needs no tensor library and takes any dtype (LeRobot checkpoints hold bfloat16).

    Raises:
        ValueError: ``path`` is not a readable safetensors file (names the file).
    """
    import hashlib
    import struct

    path = Path(path)
    try:
        with path.open("rb") as f:
            (header_len,) = struct.unpack("<Q", f.read(8))
            header = json.loads(f.read(header_len))
            data = f.read()
        tensors = {k: v for k, v in header.items() if k != "__metadata__"}
        digest = hashlib.sha256()
        for name in sorted(tensors):
            begin, end = tensors[name]["data_offsets"]
            if not 0 <= begin <= end <= len(data):
                raise ValueError("a tensor's data lies outside the file")
            digest.update(json.dumps([name, tensors[name]["dtype"], tensors[name]["shape"]]).encode())
            digest.update(data[begin:end])
    except (OSError, struct.error, ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a readable safetensors file ({exc})") from None
    return digest.hexdigest()[:16]
