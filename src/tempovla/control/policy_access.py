"""What a scheduler may read of the policy a rollout runs: its speed range, and extra samples of the next chunk.

A scheduler that has ``bind(policy)`` is handed the episode's chunk policy by the rollout. These helpers read it
without changing what the policy will do: :func:`chunk_sampler` draws from its own noise generator, never from the
policy's, so the chunks the robot executes are the ones it would execute under any other scheduler at the same
speeds. Three kinds of policy are understood:

* one with ``sample_chunks(obs, instruction, speed, k) -> (k, H, D)`` (a policy of your own can offer it);
* a local trained policy (:class:`tempovla.policy.adapter.TorchChunkPolicy`): one batched ``sample_actions`` call
  on k copies of the input it would build itself, with k fresh noises;
* a served one (:class:`tempovla.policy.adapter.ServedChunkPolicy`): k requests with a seed of the sampler's own.

torch is imported only when a local policy is sampled.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

#: ``(obs, instruction, speed, k) -> (k, H, D)`` actions: k samples of the next chunk with different noise.
ChunkSampler = Callable[[Mapping[str, Any], str, float, int], np.ndarray]


def policy_speed_range(policy: Any) -> tuple[float, float] | None:
    """``(lo, hi)`` of the speeds a chunk policy was trained at, or None when it does not say.

    Read from ``policy.speed_range``, a local policy's ``model.config.speed_range`` or a served policy's metadata.
    """
    for get in (
        lambda: policy.speed_range,
        lambda: policy.model.config.speed_range,
        lambda: policy.metadata["speed_range"],
    ):
        try:
            lo, hi = (float(x) for x in get())
        except (AttributeError, KeyError, TypeError, ValueError):
            continue
        if 0 < lo <= hi:
            return lo, hi
    return None


#: The fastest speed a scheduler's top tier defaults to, however wide the policy's range (set ``fast`` to go on).
FAST_CAP = 3.0
#: The top tier's default when the policy does not say its range.
FAST_UNKNOWN = 2.0


def default_fast(speed_range: tuple[float, float] | None) -> float:
    """A top tier from the policy's range: its fastest training speed, at most :data:`FAST_CAP`
    (:data:`FAST_UNKNOWN` without a range)."""
    return FAST_UNKNOWN if speed_range is None else min(speed_range[1], FAST_CAP)


def clamp_speed(speed: float, speed_range: tuple[float, float] | None) -> float:
    """``speed`` moved into the policy's training range (unchanged without one): a scheduler never asks a policy for
    a speed it refuses."""
    return float(speed) if speed_range is None else float(min(max(speed, speed_range[0]), speed_range[1]))


def speed_tiers(
    speed_range: tuple[float, float] | None, fast: float | None, medium: float | None, slow: float
) -> tuple[float, float, float]:
    """``(fast, medium, slow)``: ``fast`` unset is :func:`default_fast`, ``medium`` unset is midway between slow and
    fast, and each is then clamped into the policy's range (:func:`clamp_speed`)."""
    top = default_fast(speed_range) if fast is None else float(fast)
    mid = (top + slow) / 2 if medium is None else float(medium)
    return clamp_speed(top, speed_range), clamp_speed(mid, speed_range), clamp_speed(slow, speed_range)


def episode_seed_of(policy: Any, salt: int) -> int:
    """A seed for a sampler's own noise that follows the policy's episode seed (so each episode draws fresh samples,
    and a rerun draws the same ones) without touching the policy's generator; ``salt`` alone when it has none."""
    base = None
    generator = getattr(policy, "generator", None)
    if generator is not None and hasattr(generator, "initial_seed"):
        base = int(generator.initial_seed())
    elif isinstance(getattr(policy, "seed", None), int):
        base = int(policy.seed)
    if base is None:
        return int(salt) % 2**63
    return (int(base) * 1_000_003 + int(salt)) % 2**63


def chunk_sampler(policy: Any, seed: int) -> ChunkSampler:
    """A :data:`ChunkSampler` for ``policy`` whose noise is drawn from a generator seeded with ``seed``.

    Raises:
        TypeError: the policy offers no way to draw extra samples (a plain callable).
    """
    own = getattr(policy, "sample_chunks", None)
    if callable(own):
        return own
    model = getattr(policy, "model", None)
    if model is not None and hasattr(model, "sample_actions") and hasattr(model, "config"):
        return _torch_sampler(policy, seed)
    client = getattr(policy, "client", None)
    if client is not None and hasattr(client, "infer"):
        return _served_sampler(policy, seed)
    raise TypeError(
        f"cannot draw extra samples from a {type(policy).__name__}: it needs a method sample_chunks(obs, instruction, "
        "speed, k), or to be a TorchChunkPolicy or a ServedChunkPolicy"
    )


def _torch_sampler(policy: Any, seed: int) -> ChunkSampler:
    import torch

    from tempovla.policy.transforms import observation_inputs, stack_inputs

    generator = torch.Generator().manual_seed(int(seed))
    config = policy.model.config
    lag = int(getattr(policy, "history_lag", 0))

    def sample(obs: Mapping[str, Any], instruction: str, speed: float, k: int) -> np.ndarray:
        # the input exactly as TorchChunkPolicy.__call__ builds it, the past state of a history policy included
        inputs = observation_inputs(policy.image_keys, instruction, policy.state_keys)(obs)
        if lag:
            if not policy.history:
                raise ValueError("a policy with observation history has not been shown this episode's observations")
            inputs["state"] = np.concatenate([inputs["state"], policy.history[0]])
        noise = torch.randn(k, config.horizon, config.action_dim, generator=generator)
        out = policy.model.sample_actions(
            stack_inputs([inputs] * k),
            speed=speed,
            num_steps=policy.num_steps,
            noise=noise,
            out_of_range=policy.out_of_range,
        )
        return out.numpy()

    return sample


def _served_sampler(policy: Any, seed: int) -> ChunkSampler:
    calls = iter(range(2**62))

    def sample(obs: Mapping[str, Any], instruction: str, speed: float, k: int) -> np.ndarray:
        # a fresh seed per call and draws 0..k-1 of it: the server replays `draw` noise draws per request, so a
        # counter growing over the episode would make every request slower
        call_seed = (int(seed) * 1_000_003 + next(calls)) % 2**63
        return np.stack(
            [
                policy.client.infer(obs, instruction, speed, seed=call_seed, draw=i, num_steps=policy.num_steps)
                for i in range(k)
            ]
        )

    return sample
