"""A policy as the rollout's chunk-policy call, ``(obs, instruction, speed) -> (H, D)`` actions: a trained model loaded
here (:class:`TorchChunkPolicy`) or one served by ``tempovla serve`` (:class:`ServedChunkPolicy`).

The local one builds the policy input from the simulator's observation with the one convention
(:func:`tempovla.policy.transforms.observation_inputs`); the served one hands the raw observation to
``tempovla_client``, which applies the wire side of it (and the served model's ``state_keys``). Both draw the same noise
per chunk, so a served policy gives the same episodes as the same run evaluated locally. torch is imported only by
:class:`TorchChunkPolicy` (on use), the websocket client only by :class:`ServedChunkPolicy`: importing this module is
free.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from tempovla.policy.transforms import add_action_origin, observation_inputs

#: The environment variable a served policy's bearer token is read from (never from the command line).
TOKEN_ENV = "TEMPOVLA_TOKEN"


def is_served(run: str | os.PathLike) -> bool:
    """Whether a policy spec names a policy served by ``tempovla serve`` (``ws://HOST:PORT``) rather than a run."""
    return str(run).startswith(("ws://", "wss://"))


class TorchChunkPolicy:
    """Adapts a trained :class:`~tempovla.policy.model.TempoPolicy` to the rollout's chunk-policy call.

    Args:
        model: the loaded policy (:func:`~tempovla.policy.train.load_policy`).
        num_inference_steps: Euler steps of the sampler.
        seed: seeds the noise generator (:meth:`reseed` once per episode; chunk k takes the k-th ``(1, H, D)`` draw).
        out_of_range: ``"clamp"`` or ``"error"`` instead of the run's own speed-range rule; None keeps the run's
            (:func:`tempovla.policy.config.resolve_speed`).

    A policy with observation history (``config.history_lag`` > 0) keeps the states it is shown: the loop calls
    :meth:`reset` at each episode's start and :meth:`observe` with every observation, the first one included
    (:func:`tempovla.control.rollout.rollout` does), and the chunk call adds the state of ``history_lag`` steps ago
    (the episode's first state while there are fewer), as training did.
    """

    def __init__(
        self, model: Any, *, num_inference_steps: int = 10, seed: int = 0, out_of_range: str | None = None
    ) -> None:
        import torch

        self.model = model
        self.out_of_range = out_of_range
        self.num_steps = num_inference_steps
        self.generator = torch.Generator().manual_seed(seed)
        self.image_keys = tuple(model.config.image_keys)
        self.state_keys = tuple(getattr(model.config, "state_keys", ()))
        self.history_lag = int(getattr(model.config, "history_lag", 0))
        # the states shown since the episode began, the newest last; full, its first is history_lag steps back
        self.history: deque[np.ndarray] = deque(maxlen=self.history_lag + 1)
        # built once: observe runs at every environment step
        self._state_of = observation_inputs((), "", self.state_keys)

    def reseed(self, seed: int) -> None:
        self.generator.manual_seed(seed)

    def reset(self) -> None:
        """A new episode: forget the states of the last one."""
        self.history.clear()

    def observe(self, obs: Mapping[str, Any]) -> None:
        """Show the policy an observation of the episode (each one, after every step): its observation history."""
        if self.history_lag:
            self.history.append(self._state_of(obs)["state"])

    def __call__(self, obs: Mapping[str, Any], instruction: str, speed: float) -> np.ndarray:
        import torch

        c = self.model.config
        noise = torch.randn(1, c.horizon, c.action_dim, generator=self.generator)
        inputs = observation_inputs(self.image_keys, instruction, self.state_keys)(obs)
        if self.history_lag:
            if not self.history:
                raise ValueError(
                    f"this policy sees the state of {self.history_lag} steps ago: show it every observation with "
                    "observe(obs), the episode's first one included (tempovla's rollout does)"
                )
            inputs["state"] = np.concatenate([inputs["state"], self.history[0]])
        chunk = self.model.sample_actions(
            inputs, speed=speed, num_steps=self.num_steps, noise=noise, out_of_range=self.out_of_range
        )[0].numpy()
        return add_action_origin(chunk, obs, getattr(c, "action_origin", ""))


def _client(url: str, **kwargs: Any) -> Any:
    try:
        from tempovla_client import PolicyClient
    except ImportError as exc:  # websockets / msgpack missing
        raise ImportError("a served policy needs the serve extra: pip install -e '.[serve]'") from exc
    return PolicyClient(url, token=os.environ.get(TOKEN_ENV) or None, **kwargs)


def served_metadata(url: str) -> dict[str, Any]:
    """The model metadata a served policy reports on connect (what its health endpoint gives)."""
    try:
        with _client(url, timeout=30, retry_for=5) as client:
            return dict(client.metadata)
    except (ConnectionError, TimeoutError, OSError) as exc:
        raise ValueError(f"cannot reach the served policy at {url}: {exc}") from None


class ServedChunkPolicy:
    """A policy served by ``tempovla serve`` as the rollout's chunk policy, with the same noise as a local run.

    :meth:`reseed` sends the episode's seed with every request and counts the chunks (``draw``): the server's noise for
    chunk k is then the k-th draw of a generator seeded once per episode, exactly :class:`TorchChunkPolicy`'s, so a
    served run gives the same episodes as the same run evaluated locally (docs/serve.md, ``draw``).

    Args:
        url: ``ws://HOST:PORT`` of the server (a bearer token is read from ``$TEMPOVLA_TOKEN``).
        num_inference_steps: Euler steps asked of the server.
        seed: the first episode's noise seed (:meth:`reseed`).
        out_of_range: clamp the speed to the served ``speed_range`` before sending (a single-speed baseline run at
            other speeds); None leaves the speed to the server's own rule.
    """

    def __init__(
        self, url: str, *, num_inference_steps: int = 10, seed: int = 0, out_of_range: str | None = None
    ) -> None:
        self.client = _client(url, timeout=120, retry_for=30)
        self.metadata = self.client.connect()
        self.image_keys = tuple(self.metadata.get("image_keys", ()))
        self.num_steps = num_inference_steps
        self.out_of_range = out_of_range
        self.reseed(seed)

    def reseed(self, seed: int) -> None:
        self.seed, self.draw = int(seed), 0

    def __call__(self, obs: Mapping[str, Any], instruction: str, speed: float) -> np.ndarray:
        if self.out_of_range is not None:
            from tempovla.policy.config import resolve_speed

            speed = resolve_speed(speed, self.metadata["speed_range"], self.out_of_range)
        # The raw observation goes to the client: tempovla_client owns the wire-side convention (it composes the
        # served model's `state_keys` and picks its cameras from the simulator's own keys), and it cannot import ours.
        # a policy of targets relative to the hand answers offsets: the client adds the hand's position (obs holds it)
        chunk = self.client.infer(obs, instruction, speed, seed=self.seed, draw=self.draw, num_steps=self.num_steps)
        self.draw += 1
        return chunk

    def close(self) -> None:
        self.client.close()
