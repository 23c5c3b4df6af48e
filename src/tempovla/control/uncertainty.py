"""Uncertainty-aware speed: slow where the policy's own samples of the next chunk disagree.

At every chunk boundary the scheduler draws ``k`` flow-matching samples of the next chunk with different noise, at a
reference speed ``ref`` (1x unless set), and measures how much their translations disagree (:func:`chunk_spread`).
A policy is sure of itself in free space, where every sample heads the same way, and unsure near contact, where
one sample grasps a little to the left and another a little to the right: DemoSpeedup reads the same signal as
the entropy of a demonstration's actions. Low spread runs ``fast``, high spread ``slow``, the rest ``medium``.

Calibration, the thresholds between the tiers:

* running quantiles (the default): the spread of this chunk against the spreads seen so far in the episode; at or
  below their ``qlow`` quantile is ``fast``, at or above their ``qhigh`` quantile ``slow``. The first ``warmup``
  chunks run ``medium`` while there is nothing to compare with. Scale-free: it needs no knowledge of the policy.
* fixed thresholds: ``low`` and ``high`` in the units of :func:`chunk_spread`, set both.

The samples are drawn from the scheduler's own noise generator (:func:`tempovla.control.policy_access.chunk_sampler`),
so the chunk the robot executes is the one the policy draws anyway. The cost is one batched model call of ``k``
samples per chunk, reported as ``blocked_s``. A failure to sample (a policy that cannot be sampled, a sampler that
raises, samples of the wrong shape or not finite) never stops the rollout: that chunk runs at ``fallback`` and the
fault is counted by kind in :meth:`UncertaintyScheduler.stats` (``faults``, ``fault_count``), as the VLM scheduler
counts its own.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tempovla.common import check_speed
from tempovla.control.context import ChunkContext
from tempovla.control.policy_access import (
    ChunkSampler,
    chunk_sampler,
    clamp_speed,
    episode_seed_of,
    policy_speed_range,
    speed_tiers,
)

#: Options of ``uncertainty:key=value,...``.
UNCERTAINTY_OPTIONS = ("k", "fast", "medium", "slow", "fallback", "low", "high", "qlow", "qhigh", "warmup", "ref")
#: What can go wrong when sampling, counted per kind.
FAULT_KINDS = ("no_sampler", "sample_error", "bad_samples")
#: The translation dimensions of an action (LIBERO's OSC_POSE delta: x, y, z first).
TRANSLATION = (0, 1, 2)


class SamplingFault(Exception):
    """A failed draw of samples; ``kind`` is one of :data:`FAULT_KINDS`."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind


def chunk_spread(samples: np.ndarray, dims: Sequence[int] = TRANSLATION, scale: float = 1.0) -> float:
    """How much ``k`` samples of one chunk disagree: per step, the root mean square over ``dims`` of the standard
    deviation across the samples (population, ``ddof=0``), averaged over the H steps and divided by ``scale``.

    Args:
        samples: ``(k, H, D)`` actions, ``k >= 2``.
        dims: the action dimensions compared (the translation by default).
        scale: the speed the samples were drawn at: a re-timed delta action grows with the speed, so dividing by it
            makes spreads drawn at different speeds comparable (per 1x step, in action units).

    Returns:
        0 for identical samples; ``sigma`` for samples whose ``dims`` are independent draws of a normal distribution
        of standard deviation ``sigma`` (in the limit of many samples); ``c / sqrt(len(dims))`` for two samples that
        differ by ``2c`` in one dimension.

    Raises:
        ValueError: the samples are not ``(k >= 2, H >= 1, D)``, lack a dimension of ``dims``, or are not finite.
    """
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim != 3 or x.shape[0] < 2 or x.shape[1] < 1:
        raise ValueError(f"expected (k >= 2, H, D) samples, got shape {x.shape}")
    if max(dims) >= x.shape[2]:
        raise ValueError(f"samples have {x.shape[2]} action dimensions, the spread reads dimensions {tuple(dims)}")
    if not np.isfinite(x).all():
        raise ValueError("samples are not finite")
    std = x[:, :, list(dims)].std(axis=0)  # (H, len(dims))
    return float(np.sqrt(np.mean(std**2, axis=1)).mean() / scale)


@dataclass
class UncertaintyScheduler:
    """Slow where K samples of the next chunk disagree (see the module docstring).

    Args:
        k: samples per chunk (>= 2).
        fast: speed of a low spread; unset, the top of the policy's training range, at most 3 (2 when unknown).
        medium: speed in between; unset, midway between ``slow`` and ``fast``.
        slow: speed of a high spread.
        fallback: speed of a chunk whose sampling failed.
        low, high: fixed spread thresholds (both or neither); unset, running quantiles of the episode's spreads.
        qlow, qhigh: the running quantiles (``0 <= qlow <= qhigh <= 1``).
        warmup: chunks at ``medium`` before running quantiles are trusted (>= 1).
        ref: the speed the samples are drawn at.
        seed: mixed with the policy's episode seed into the samples' own noise seed.

    Every speed is clamped into the policy's training range once bound (:meth:`bind`).
    """

    k: int = 4
    fast: float | None = None
    medium: float | None = None
    slow: float = 1.0
    fallback: float = 1.0
    low: float | None = None
    high: float | None = None
    qlow: float = 0.5
    qhigh: float = 0.8
    warmup: int = 3
    ref: float = 1.0
    seed: int = 0
    name: str = "uncertainty"
    _range: tuple[float, float] | None = field(default=None, init=False, repr=False)
    _speeds: dict = field(default_factory=dict, init=False, repr=False)
    _sampler: ChunkSampler | None = field(default=None, init=False, repr=False)
    _no_sampler: str = field(default="not bound to a policy (rollout() binds it)", init=False, repr=False)
    _spreads: list = field(default_factory=list, init=False, repr=False)
    _stats: dict = field(default_factory=dict, init=False, repr=False)
    _fallback_given: float = field(default=1.0, init=False, repr=False)

    def __post_init__(self) -> None:
        if not (float(self.k) == int(self.k) and int(self.k) >= 2):
            raise ValueError(f"uncertainty scheduler needs an integer k >= 2 samples, got {self.k}")
        if not (float(self.warmup) == int(self.warmup) and int(self.warmup) >= 1):
            raise ValueError(f"uncertainty scheduler needs an integer warmup >= 1, got {self.warmup}")
        self.k, self.warmup = int(self.k), int(self.warmup)
        for what in ("fast", "medium", "slow", "fallback", "ref"):
            if getattr(self, what) is not None:
                check_speed(getattr(self, what), f"uncertainty scheduler {what} speed")
        if (self.low is None) != (self.high is None):
            raise ValueError("uncertainty scheduler needs both fixed thresholds low and high, or neither")
        if self.low is not None and not 0 <= self.low <= self.high:
            raise ValueError(f"uncertainty scheduler needs 0 <= low <= high, got low={self.low}, high={self.high}")
        if not 0 <= self.qlow <= self.qhigh <= 1:
            raise ValueError(
                f"uncertainty scheduler needs 0 <= qlow <= qhigh <= 1, got qlow={self.qlow}, qhigh={self.qhigh}"
            )
        self._fallback_given = float(self.fallback)
        self._resolve(None)
        self.reset()

    # ------------------------------------------------------------------------------------------------ Scheduler API
    def bind(self, policy: Any) -> None:
        """The episode's policy: its speed range clamps the tiers, and it is sampled with the scheduler's own noise
        (seeded from the policy's episode seed). Never raises: a policy that cannot be sampled makes every chunk a
        ``no_sampler`` fault."""
        self._resolve(policy_speed_range(policy))
        try:
            self._sampler = chunk_sampler(policy, episode_seed_of(policy, self.seed))
        except TypeError as exc:
            self._sampler, self._no_sampler = None, str(exc)

    def speed(self, ctx: ChunkContext) -> float:
        t0 = time.perf_counter()
        try:
            spread = self.measure(ctx)
        except SamplingFault as fault:
            return self._fault(fault.kind, str(fault))
        except Exception as exc:  # noqa: BLE001 - a failing sampler is a counted fault, never a crash
            return self._fault("sample_error", f"{type(exc).__name__}: {exc}")
        finally:
            self._stats["blocked_s"] += time.perf_counter() - t0
        tier = self.tier(spread)
        self._spreads.append(spread)
        self._stats["tiers"][tier] += 1
        value = self._speeds[tier]
        self._stats["decisions"].append(value)
        return value

    def min_speed(self) -> float:
        return min(*self._speeds.values(), self.fallback)

    def reset(self) -> None:
        """A new episode: no spreads to compare with, fresh counters (the bound sampler stays until the next bind)."""
        self._spreads = []
        self._stats = {
            "faults": dict.fromkeys(FAULT_KINDS, 0),
            "first_fault": None,
            "tiers": dict.fromkeys(("fast", "medium", "slow"), 0),
            "decisions": [],
            "blocked_s": 0.0,
        }

    def stats(self) -> dict:
        return {
            "faults": dict(self._stats["faults"]),
            "fault_count": sum(self._stats["faults"].values()),
            "first_fault": self._stats["first_fault"],
            "tiers": dict(self._stats["tiers"]),
            "speeds": dict(self._speeds),
            "speed_range": list(self._range) if self._range is not None else None,
            "spreads": list(self._spreads),
            "decisions": list(self._stats["decisions"]),
            "blocked_s": self._stats["blocked_s"],
            "k": self.k,
            "calibration": "fixed" if self.low is not None else "running",
        }

    # ------------------------------------------------------------------------------------------------------ signal
    def measure(self, ctx: ChunkContext) -> float:
        """The spread of ``k`` samples of the next chunk at ``ctx``'s observation; :class:`SamplingFault` on failure."""
        if self._sampler is None:
            raise SamplingFault("no_sampler", self._no_sampler)
        ref = clamp_speed(self.ref, self._range)
        samples = self._sampler(ctx.obs, ctx.instruction, ref, self.k)
        try:
            return chunk_spread(samples, scale=ref)
        except ValueError as exc:
            raise SamplingFault("bad_samples", str(exc)) from None

    def tier(self, spread: float) -> str:
        """``"fast"``, ``"medium"`` or ``"slow"`` for ``spread``, against the thresholds (fixed, or the running
        quantiles of the spreads seen before it in the episode)."""
        if self.low is not None:
            lo, hi = self.low, self.high
        elif len(self._spreads) < self.warmup:
            return "medium"
        else:
            lo, hi = np.quantile(np.asarray(self._spreads), [self.qlow, self.qhigh])
        if spread <= lo:
            return "fast"
        if spread >= hi:
            return "slow"
        return "medium"

    # ------------------------------------------------------------------------------------------------------ helpers
    def _resolve(self, speed_range: tuple[float, float] | None) -> None:
        self._range = speed_range
        fast, medium, slow = speed_tiers(speed_range, self.fast, self.medium, self.slow)
        self._speeds = {"fast": fast, "medium": medium, "slow": slow}
        self.fallback = clamp_speed(self._fallback_given, speed_range)

    def _fault(self, kind: str, detail: str) -> float:
        self._stats["faults"][kind] += 1
        if self._stats["first_fault"] is None:
            self._stats["first_fault"] = detail
        self._stats["decisions"].append(None)
        return self.fallback
