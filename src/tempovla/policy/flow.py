"""Flow matching as small stateless functions.

Time convention (the only place it is written down)
---------------------------------------------------
The flow time ``t`` runs from **0 = pure noise** to **1 = clean actions**::

    x_t = (1 - t) * noise + t * actions          interpolation (a straight path)
    u   = actions - noise                         the velocity the network learns, d x_t / d t
    x_{t + dt} = x_t + dt * v(x_t, t)             Euler integration from t = 0 up to t = 1, dt = 1 / num_steps

pi0 / openpi write the same path with ``t`` reversed (1 = noise); their Beta(1.5, 1) time distribution, which puts
more weight on the noisy end, becomes ``t = 1 - Beta(1.5, 1)`` here.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

#: Smallest distance of a training time from the noise end: pi0 keeps t away from pure noise by 1e-3 too.
T_EPS = 1e-3


def sample_time(batch: int, distribution: str = "beta", *, generator: torch.Generator | None = None) -> torch.Tensor:
    """Training flow times, ``(B,)`` float32 in ``[0, 1 - T_EPS]``.

    Args:
        batch: B.
        distribution: ``"beta"`` (``1 - Beta(1.5, 1)``, emphasising the noisy end) or ``"uniform"``.
        generator: torch RNG for reproducibility.
    """
    if distribution == "uniform":
        u = torch.rand(batch, generator=generator)
    elif distribution == "beta":
        # Beta(1.5, 1) by inverse CDF (F(x) = x^1.5), so a torch.Generator can drive it.
        u = 1.0 - torch.rand(batch, generator=generator) ** (1.0 / 1.5)
    else:
        raise ValueError(f"unknown time distribution {distribution!r}; expected 'beta' or 'uniform'")
    return u * (1.0 - T_EPS)


def interpolate(noise: torch.Tensor, actions: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``x_t = (1 - t) * noise + t * actions``; ``noise``/``actions`` ``(B, H, D)``, ``t`` ``(B,)``."""
    tt = t.reshape(-1, *([1] * (actions.dim() - 1)))
    return (1.0 - tt) * noise + tt * actions


def target_velocity(noise: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """``u = actions - noise``, ``(B, H, D)``."""
    return actions - noise


def euler_integrate(
    velocity: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], noise: torch.Tensor, num_steps: int
) -> torch.Tensor:
    """Integrate ``dx/dt = velocity(x, t)`` from ``t = 0`` (``x = noise``) to ``t = 1`` with fixed Euler steps.

    Args:
        velocity: ``(x (B, H, D), t (B,)) -> (B, H, D)``.
        noise: ``(B, H, D)`` starting point.
        num_steps: number of equal steps (``>= 1``).

    Returns:
        ``(B, H, D)`` the sample at ``t = 1``.
    """
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    x = noise
    dt = 1.0 / num_steps
    for i in range(num_steps):
        t = torch.full((x.shape[0],), i * dt, dtype=x.dtype, device=x.device)
        x = x + dt * velocity(x, t)
    return x


def masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per-sample mean squared error over the valid steps only, ``(B,)``.

    Args:
        pred: ``(B, H, D)``.
        target: ``(B, H, D)``.
        mask: ``(B, H)`` bool, True where the target step is a real re-timed action (padding past the episode end is
            False and contributes nothing).
    """
    m = mask.to(pred.dtype)
    per_step = ((pred - target) ** 2).mean(dim=-1)
    # A sample always has >= 1 valid step (its first); the clamp only guards a hand-built all-padding batch.
    return (per_step * m).sum(dim=1) / m.sum(dim=1).clamp_min(1.0)
