"""The episodes log of a sweep: a JSON-lines file, first line the configuration, then one record per finished episode.

Each record is appended and flushed as its episode ends, so a killed sweep loses at most the episode it was writing;
:func:`read_log` gives back the finished ones (``resume``), and refuses a log written under another configuration,
naming the first differing field (only :data:`~tempovla.eval.config.EXECUTION_FIELDS` may change).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import IO, Any

from tempovla.common import json_default
from tempovla.eval.config import EXECUTION_FIELDS, RESULTS_VERSION, EvalConfig
from tempovla.eval.jobs import episode_key, policy_facts

#: The first line of an episodes log.
LOG_FORMAT = "tempovla.eval.episodes"


def log_header(
    policies: dict[str, str], config: EvalConfig, facts: dict[str, dict[str, Any]] | None = None
) -> dict[str, Any]:
    """The first line of an episodes log: everything that decides the episodes' results."""
    config_dict = {**asdict(config), "policies": {k: str(v) for k, v in policies.items()}}
    facts = facts or {name: policy_facts(run) for name, run in policies.items()}
    config_dict["checkpoints"] = {k: facts[k]["checkpoint"] or checkpoint_fingerprint(v) for k, v in policies.items()}
    return {"format": LOG_FORMAT, "version": RESULTS_VERSION, "config": json.loads(json.dumps(config_dict))}


def checkpoint_fingerprint(run: str | os.PathLike) -> str:
    """``<checkpoint>:<fingerprint of its weights>`` of a run's latest checkpoint
    (:func:`~tempovla.common.weights_fingerprint`): a retrained run is another policy, and its episodes must not be
    resumed into the old one's."""
    from tempovla.common import weights_fingerprint
    from tempovla.policy.train import checkpoints

    ckpts = checkpoints(Path(run))
    if not ckpts:
        raise ValueError(f"{run}: no checkpoint to evaluate")
    return f"{ckpts[-1].name}:{weights_fingerprint(ckpts[-1] / 'model.safetensors')}"


def read_records(path: str | os.PathLike) -> list[dict]:
    """The per-episode records of a ``tempovla eval --json`` results file (its ``per_episode``) or of an episodes log
    (a ``.jsonl`` file: every line after the header), whatever configuration wrote them: for scripts that compare
    finished sweeps. An unreadable or malformed file is a one-line ``ValueError`` naming it."""
    path = Path(path)
    try:
        text = path.read_text()
        if path.suffix == ".jsonl":
            return [json.loads(line) for line in text.splitlines()[1:] if line.strip()]
        results = json.loads(text)
    except OSError as exc:
        raise ValueError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    if not isinstance(results, dict) or not isinstance(results.get("per_episode"), list):
        raise ValueError(f"{path}: no 'per_episode' list in it; give tempovla eval's --json file or its episodes log")
    return results["per_episode"]


def read_log(path: str | os.PathLike, header: dict[str, Any]) -> dict[tuple, dict]:
    """The finished episodes of a log written under ``header``'s configuration, by :func:`episode_key`.

    A missing or empty log is no episode; a torn last line (the process was killed while writing it) is dropped; a
    log of another configuration raises ``ValueError`` naming the first differing field.
    """
    path = Path(path)
    if not path.is_file() or path.stat().st_size == 0:
        return {}
    lines = path.read_text().splitlines()
    try:
        saved = json.loads(lines[0])
    except json.JSONDecodeError:
        raise ValueError(f"{path}: the first line is not a JSON header; not an episodes log") from None
    if saved.get("format") != LOG_FORMAT:
        raise ValueError(f"{path}: not a tempovla episodes log (format {saved.get('format')!r})")
    if saved.get("version") != header["version"]:
        raise ValueError(
            f"{path}: episodes log version {saved.get('version')!r}, this tempovla writes {header['version']}"
        )
    old, new = saved["config"], header["config"]
    for key in sorted(set(old) | set(new)):
        if key not in EXECUTION_FIELDS and old.get(key) != new.get(key):
            raise ValueError(
                f"cannot resume {path}: it was written with {key}={old.get(key)!r}, this run has {key}={new.get(key)!r}"
            )
    done: dict[tuple, dict] = {}
    for i, line in enumerate(lines[1:], start=2):
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines):
                break  # torn by a kill mid-write: that episode runs again
            raise ValueError(f"{path}: line {i} is not JSON") from None
        done[episode_key(rec["policy"], rec["condition"], rec["task"], rec["episode"], rec["seed"])] = rec
    return done


class EpisodesLog:
    """An open episodes log: :meth:`write` appends records and flushes; None path: a log that keeps nothing.

    Args:
        path: the log file (None: no log).
        header: :func:`log_header` of this sweep, written as the first line of a new log.
        append: continue an existing log (a torn last line, from a kill mid-write, is cut first: its episode runs
            again); otherwise the log is started over.
    """

    def __init__(self, path: str | os.PathLike | None, header: dict[str, Any], *, append: bool) -> None:
        self.file: IO[str] | None = None
        if path is None:
            return
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if append and path.is_file() and path.stat().st_size > 0:
            text = path.read_bytes()
            if not text.endswith(b"\n"):
                with path.open("r+b") as f:
                    f.truncate(text.rfind(b"\n") + 1)
            self.file = path.open("a")
            return
        self.file = path.open("w")
        self.file.write(json.dumps(header) + "\n")
        self.file.flush()

    def write(self, records: list[dict]) -> None:
        if self.file is None:
            return
        for rec in records:
            self.file.write(json.dumps(rec, default=json_default) + "\n")
            self.file.flush()

    def close(self) -> None:
        if self.file is not None:
            self.file.close()
            self.file = None
