"""One demonstration in memory (:class:`Episode`): what every reader returns and every writer takes.

Its own module, below the readers (:mod:`tempovla.data.episodes`, :mod:`tempovla.data.lerobot`), so that they share
it without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Episode:
    """One demonstration.

    Attributes:
        name: its key in the file (``demo_3``), prefixed with the file stem when read from a directory.
        actions: ``(T, D)`` float64.
        obs: observation arrays, each ``(T, ...)``.
        states: ``(T, S)`` simulator states, or None.
        attrs: file-level attributes merged with the episode's own (the episode's win).
        extras: other per-step arrays (``rewards``, ``dones``).
    """

    name: str
    actions: np.ndarray
    obs: dict[str, np.ndarray] = field(default_factory=dict)
    states: np.ndarray | None = None
    attrs: dict[str, Any] = field(default_factory=dict)
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.actions)
