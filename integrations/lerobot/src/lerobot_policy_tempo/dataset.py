"""Online VSTA on any ``LeRobotDataset`` (TempoVLA Section 3.2): every draw re-times an episode afresh.

The base dataset must load 1x action chunks of H steps (``delta_timestamps={"action": [0, 1/fps, ..., (H-1)/fps]}``,
what ``lerobot-train`` asks for from the policy's ``action_delta_indices``). Item ``i``:

1. the episode of base row ``i`` (the sampler's episode-aware, length-weighted choice is kept), a speed drawn
   uniformly from ``speeds``;
2. ``tempovla.retime.retime`` of the whole episode (segmented once, at construction: segmentation does not depend on
   the speed), with fresh chunk-start offsets;
3. the valid output step ``j`` whose source frame is nearest row ``i``'s frame: the observation is the base item of
   that source frame (images, state, task, all transforms), the action target is ``r.actions[j : j + H]``, padded
   with its last step past the end, and ``action_is_pad`` marks that padding;
4. ``observation.speed`` = s, shape ``(1,)`` float32.

Re-timing is tempovla's (numpy, ``tempovla.retime``); this class only adapts indices and tensors. Action statistics
stay those of the 1x data (the normalizer's), as in the paper.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from lerobot_policy_tempo.common import OBS_SPEED
from tempovla.common import parse_speeds
from tempovla.retime import MODES, ActionLayout, retime, segment
from tempovla.retime.core import validate_actions


class VSTADataset(torch.utils.data.Dataset):
    """A LeRobotDataset whose action chunks are re-timed to a random training speed per draw.

    Args:
        base: a ``LeRobotDataset`` with 1x ``action`` chunks (``delta_timestamps``).
        speeds: training speeds, drawn uniformly.
        layout: tempovla action layout (preset name or ``ActionLayout``) of the dataset's ``action``.
        mode: ``"exact"`` or ``"paper"`` re-timing.
        seed: None: fresh randomness each draw (online VSTA, the same item differs between epochs); an int: item
            ``i`` is a pure function of ``(seed, i)`` (reproducible, independent of workers).

    Every other attribute (``meta``, ``episodes``, ``num_frames``, ...) is the base dataset's, so ``lerobot-train``'s
    sampler and logging work unchanged.
    """

    def __init__(
        self,
        base: Any,
        speeds: Sequence[float] = (0.5, 0.75, 1.0, 1.25, 1.5),
        layout: str | ActionLayout = "libero",
        *,
        mode: str = "exact",
        seed: int | None = None,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown re-timing mode {mode!r}; expected one of {', '.join(MODES)}")
        self.base = base
        self.speeds = tuple(sorted(parse_speeds(list(speeds))))
        self.layout = ActionLayout.preset(layout) if isinstance(layout, str) else layout
        self.mode = mode
        self.seed = seed
        deltas = (getattr(base, "delta_timestamps", None) or {}).get("action")
        if not deltas:
            raise ValueError("the base dataset loads single actions: pass delta_timestamps={'action': [...]} chunks")
        steps = np.rint(np.asarray(deltas, dtype=np.float64) * base.fps).astype(int)
        if not np.array_equal(steps, np.arange(len(steps))):
            raise ValueError(
                f"action delta_timestamps must be 0, 1/fps, ..., (H-1)/fps (a chunk from the current frame), "
                f"got frame offsets {steps.tolist()}"
            )
        self.horizon = len(steps)
        table = base.hf_dataset.with_format(None).data  # arrow: read the columns once, without decoding images
        episode = table.column("episode_index").to_numpy()
        frame = table.column("frame_index").to_numpy()
        actions = np.asarray(table.column("action").combine_chunks().flatten().to_numpy(), dtype=np.float64)
        actions = actions.reshape(len(episode), -1)
        self._episode_of_row = episode
        self._frame_of_row = frame
        self._episodes: dict[int, dict[str, np.ndarray]] = {}
        for e in np.unique(episode):
            rows = np.flatnonzero(episode == e)
            rows = rows[np.argsort(frame[rows])]
            if not np.array_equal(frame[rows], np.arange(len(rows))):
                raise ValueError(f"episode {int(e)} has missing frames: frame_index is not 0..{len(rows) - 1}")
            a = validate_actions(actions[rows], self.layout, f"episode {int(e)} actions")
            self._episodes[int(e)] = {"rows": rows, "actions": a, "bounds": segment(a, self.layout)}

    def __len__(self) -> int:
        return len(self.base)

    def __getattr__(self, name: str) -> Any:
        if name == "base":  # not yet set: avoid recursion during unpickling
            raise AttributeError(name)
        return getattr(self.base, name)

    def _rng(self, index: int) -> np.random.Generator:
        return np.random.default_rng() if self.seed is None else np.random.default_rng([self.seed, int(index)])

    def sample(self, index: int) -> tuple[int, float, np.ndarray, np.ndarray]:
        """The numpy part of item ``index``: ``(base row of the observation, speed, (H, D) actions, (H,) is_pad)``."""
        rng = self._rng(index)
        ep = self._episodes[int(self._episode_of_row[index])]
        speed = self.speeds[int(rng.integers(len(self.speeds)))]
        r = retime(ep["actions"], speed, self.layout, rng=rng, mode=self.mode, boundaries=ep["bounds"], validate=False)
        valid = np.flatnonzero(r.valid)
        frame = int(self._frame_of_row[index])
        nearest = np.abs(r.source[valid] - frame)
        choices = valid[nearest == nearest.min()]
        j = int(choices[rng.integers(len(choices))])
        chunk = r.actions[j : j + self.horizon]
        n = len(chunk)
        target = np.empty((self.horizon, chunk.shape[1]), dtype=np.float32)
        target[:n] = chunk
        target[n:] = chunk[-1]  # filler, masked by action_is_pad
        is_pad = np.zeros(self.horizon, dtype=bool)
        is_pad[n:] = True
        return int(ep["rows"][int(r.source[j])]), float(speed), target, is_pad

    def __getitem__(self, index: int) -> dict[str, Any]:
        row, speed, target, is_pad = self.sample(int(index))
        item = dict(self.base[row])
        item["action"] = torch.from_numpy(target)
        item["action_is_pad"] = torch.from_numpy(is_pad)
        item[OBS_SPEED] = torch.tensor([speed], dtype=torch.float32)
        return item
