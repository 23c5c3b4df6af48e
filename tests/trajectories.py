"""Synthetic trajectories shared by the tests."""

import numpy as np


def piecewise_trajectory(
    rng: np.random.Generator, n_pieces: int = 5, piece_len: tuple[int, int] = (10, 60)
) -> np.ndarray:
    """A LIBERO-like 7-dim trajectory: constant-direction pieces with noise, and gripper switches."""
    rows = []
    grip = -1.0
    for _ in range(n_pieces):
        n = int(rng.integers(*piece_len))
        direction = rng.normal(size=6)
        direction[3:] *= 0.1
        piece = direction * rng.uniform(0.2, 0.8) + rng.normal(scale=0.02, size=(n, 6))
        if rng.random() < 0.4:
            grip = -grip
        rows.append(np.concatenate([piece, np.full((n, 1), grip)], axis=1))
    return np.concatenate(rows)
