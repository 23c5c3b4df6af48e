"""Episode readers and writers (HDF5, npz), and the demonstrations bundled with tempovla."""

from tempovla.data.bundled import BUNDLED, bundled_path
from tempovla.data.episodes import EPISODE_SUFFIXES, Episode, read_episodes, write_episodes

__all__ = ["BUNDLED", "EPISODE_SUFFIXES", "Episode", "bundled_path", "read_episodes", "write_episodes"]
