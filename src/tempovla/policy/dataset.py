"""Online VSTA training samples: every draw re-times a demonstration afresh (TempoVLA Section 3.2, online chunk-start
sampling).

Sample ``i`` is a pure function of ``(seed, i)``: its own ``numpy`` generator picks the demonstration (weighted by
length), the speed (uniform over the training set), the re-timing offsets, a valid output step ``j``, and the flow
noise and time. The observation is the source frame ``r.source[j]`` (observations exist only at valid steps); the target
is ``r.actions[j : j + H]``, padded past the episode end and masked there, and with an action origin its position
columns are relative to the hand's observed position at that frame. Because nothing depends on which worker or
process computes a sample, results do not change with ``num_workers`` or the number of DDP ranks, and resuming at step
k only needs k.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from tempovla.policy.flow import T_EPS
from tempovla.policy.transforms import ORIGIN_COLUMNS, STATE, compose_state, observation_inputs
from tempovla.retime import ActionLayout, retime, segment
from tempovla.retime.core import validate_actions


@dataclass(frozen=True)
class Demo:
    """One demonstration prepared for sampling: validated once, segmented once (segmentation is speed-independent)."""

    name: str
    actions: np.ndarray  # (T, D) float64
    states: np.ndarray  # (T, S) float32
    instruction: str
    bounds: np.ndarray  # (K + 1,) int64
    images: dict[str, np.ndarray]  # key -> (T, H, W, 3) uint8
    state_keys: tuple[str, ...] = ()  # the obs keys the state was composed of; () = obs/state or the sim states
    obs_names: str = "tempovla"  # the naming of the episode's observations (tempovla.data.obs_names)
    origins: np.ndarray | None = None  # (T, 3) the hand's position per frame, with an action origin

    def inputs(self, frame: int, past: int | None = None) -> dict[str, Any]:
        """The policy input of one frame: its state, cameras and instruction (:mod:`tempovla.policy.transforms`);
        with ``past``, that frame's state follows the current one (the observation history)."""
        state = self.states[frame] if past is None else np.concatenate([self.states[frame], self.states[past]])
        # a copy of each frame: frames memory-mapped read-only (tempovla.data.frame_cache) stay untouched by the batch
        obs = {STATE: state, **{key: np.array(frames[frame]) for key, frames in self.images.items()}}
        return observation_inputs(tuple(self.images), self.instruction)(obs)


def prepare_demos(
    episodes: Sequence[Any],
    layout: ActionLayout,
    *,
    state_key: str = "state",
    state_keys: Sequence[str] = (),
    image_keys: Sequence[str] = (),
    default_instruction: str = "perform the task",
    action_origin: str = "",
) -> list[Demo]:
    """Validate and segment episodes (``tempovla.data.Episode`` or anything with the same attributes).

    The state is composed of ``obs[k]`` for ``k`` in ``state_keys`` when given; else it is ``obs[state_key]`` when
    present; else, for an episode in LIBERO's or LeRobot's naming (its ``obs_names`` attribute), that naming's own
    state (:data:`~tempovla.data.obs_names.DEFAULT_STATE_KEYS`); else the simulator ``states``. A missing state key or
    camera (naming the key and the keys there are), a width that does not match the layout, a state width or a
    naming that differs between episodes raises a one-line ``ValueError``. With ``action_origin`` (an observation
    key of the hand's position, :attr:`~tempovla.policy.config.ModelConfig.action_origin`) each demo keeps that
    position per frame; the layout must have its absolute position in the first three columns.
    """
    from tempovla.data.obs_names import DEFAULT_STATE_KEYS

    if not episodes:
        raise ValueError("no episodes to train on")
    if action_origin:
        check_origin_layout(layout)
    demos: list[Demo] = []
    for ep in episodes:
        actions = validate_actions(ep.actions, layout, f"episode {ep.name!r} actions")
        obs = getattr(ep, "obs", {}) or {}
        attrs = getattr(ep, "attrs", {}) or {}
        naming = str(attrs.get("obs_names") or "tempovla")
        keys = tuple(state_keys)
        if not keys and state_key not in obs and naming != "tempovla":
            keys = DEFAULT_STATE_KEYS[naming]
        if keys:
            states = compose_state(obs, keys, f"episode {ep.name!r}")
        elif state_key in obs:
            states = np.asarray(obs[state_key], dtype=np.float32)
            keys = () if state_key == STATE else (state_key,)
        elif getattr(ep, "states", None) is not None:
            states = np.asarray(ep.states, dtype=np.float32)
        else:
            raise ValueError(
                f"episode {ep.name!r} has neither obs/{state_key} nor states; available keys: {', '.join(sorted(obs))}"
            )
        states = states.reshape(len(states), -1)
        if len(states) != len(actions):
            raise ValueError(f"episode {ep.name!r} has {len(actions)} actions but {len(states)} states")
        if demos and naming != demos[0].obs_names:
            raise ValueError(
                f"episode {ep.name!r} is in the {naming!r} observation naming, episode {demos[0].name!r} in "
                f"{demos[0].obs_names!r}; train on one"
            )
        if demos and states.shape[1] != demos[0].states.shape[1]:
            raise ValueError(
                f"episode {ep.name!r} has state width {states.shape[1]}, "
                f"episode {demos[0].name!r} has {demos[0].states.shape[1]}"
            )
        images = {}
        for key in image_keys:
            if key not in obs:
                if key in (attrs.get("video_features") or ()):
                    raise ValueError(
                        f"episode {ep.name!r}: camera {key!r} is stored as video (mp4), which tempovla cannot decode; "
                        "convert its videos to image features, or train without this camera"
                    )
                raise ValueError(f"episode {ep.name!r} has no obs/{key}; available keys: {', '.join(sorted(obs))}")
            images[key] = np.asarray(obs[key], dtype=np.uint8)
        instruction = str(attrs.get("language_instruction") or default_instruction)
        origins = None
        if action_origin:
            if action_origin not in obs:
                raise ValueError(
                    f"episode {ep.name!r} has no obs/{action_origin} for the action origin; "
                    f"available keys: {', '.join(sorted(obs))}"
                )
            origins = np.asarray(obs[action_origin], dtype=np.float64)
            if origins.shape != (len(actions), 3):
                raise ValueError(
                    f"episode {ep.name!r}: obs/{action_origin} has shape {origins.shape}, expected "
                    f"({len(actions)}, 3): one hand position per action"
                )
        demo = Demo(ep.name, actions, states, instruction, segment(actions, layout), images, keys, naming, origins)
        demos.append(demo)
    return demos


def check_origin_layout(layout: ActionLayout) -> None:
    """An action origin applies to an absolute position in the first three columns: refuse any other layout."""
    pos = layout.parts_of("abs_position")
    if len(pos) != 1 or pos[0].cols != ORIGIN_COLUMNS:
        raise ValueError(
            f"an action origin needs absolute positions in columns 0-2 (layout eef_absolute_quat), "
            f"layout {layout.name!r} has none there"
        )


def origin_offsets(demo: Demo, span: int) -> np.ndarray:
    """``(N, 3)`` what a chunk's position targets look like relative to its origin: the 1x targets of the next
    ``span`` frames minus the hand's position at each frame (a chunk at speed ``s`` covers about ``H s`` of them)."""
    pos = demo.actions[:, ORIGIN_COLUMNS]
    t = len(pos)
    return np.concatenate([pos[k:] - demo.origins[: t - k] for k in range(min(span, t))])


def split_holdout(demos: Sequence[Demo], holdout: int) -> tuple[list[Demo], list[Demo]]:
    """The last ``holdout`` demonstrations of each instruction (task) are held out; the rest train."""
    if holdout == 0:
        return list(demos), []
    by_task: dict[str, list[Demo]] = {}
    for d in demos:
        by_task.setdefault(d.instruction, []).append(d)
    train, held = [], []
    for task, group in by_task.items():
        if len(group) <= holdout:
            raise ValueError(f"task {task!r} has {len(group)} demonstrations, cannot hold out {holdout}")
        train += group[:-holdout]
        held += group[-holdout:]
    return train, held


def compute_stats(demos: Sequence[Demo], origin_span: int = 1) -> dict[str, np.ndarray]:
    """Mean and standard deviation of states and (source, 1x) actions, as ``(width,)`` arrays. Demos with an
    action origin take their position columns' statistics from :func:`origin_offsets` over ``origin_span`` frames
    (the horizon times the fastest training speed), the targets the policy is trained on."""
    states = np.concatenate([d.states for d in demos]).astype(np.float64)
    actions = np.concatenate([d.actions for d in demos])
    mean, std = actions.mean(0), actions.std(0)
    if demos[0].origins is not None:
        offsets = np.concatenate([origin_offsets(d, origin_span) for d in demos])
        mean[ORIGIN_COLUMNS], std[ORIGIN_COLUMNS] = offsets.mean(0), offsets.std(0)
    return {"state.mean": states.mean(0), "state.std": states.std(0), "action.mean": mean, "action.std": std}


def history_stats(stats: dict[str, np.ndarray], history_lag: int) -> dict[str, np.ndarray]:
    """The statistics of a state input that carries the past state after the current one: the state's statistics
    twice (the past state is a state like any other)."""
    if not history_lag:
        return stats
    return {**stats, **{k: np.concatenate([stats[k], stats[k]]) for k in ("state.mean", "state.std")}}


def past_frame(time: np.ndarray, step: int, lag: int, length: int) -> int:
    """The last source frame at or before the time the re-timed step ``lag`` steps before ``step`` began (a merged
    step can begin between frames; ``time``: :attr:`tempovla.retime.Retimed.time`; before the first step, frame 0)."""
    return min(int(np.floor(time[max(step - lag, 0)] + 1e-9)), length - 1)


def sample_time_np(rng: np.random.Generator, distribution: str) -> float:
    """One training flow time with the distribution of :func:`tempovla.policy.flow.sample_time` (0 = noise)."""
    u = rng.random() if distribution == "uniform" else 1.0 - rng.beta(1.5, 1.0)
    return float(u * (1.0 - T_EPS))


class VSTADataset(torch.utils.data.Dataset):
    """Index ``i`` -> one freshly re-timed training sample (any ``i >= 0``; the sampler decides how many).

    Args:
        demos: from :func:`prepare_demos`.
        speeds: the training speed set.
        layout: the action layout.
        horizon: H.
        seed: with ``i``, seeds every random choice of sample ``i``.
        retime_mode: ``"exact"`` or ``"paper"``.
        time_sampling: flow time distribution (``"beta"`` or ``"uniform"``).
        history_lag: with ``> 0``, the state carries the source state of ``history_lag`` re-timed steps back after
            the current one (:func:`past_frame`), so ``state`` is ``(2 S,)``.

    Each item: ``state (S,) float32``, ``actions (H, D) float32``, ``action_mask (H,) bool``, ``speed () float32``,
    ``instruction str``, ``noise (H, D) float32``, ``time () float32``, ``images/<key> (H, W, 3) uint8`` and, with
    cameras, ``shift (cameras, 2) float32`` (uniform draws of the random shift's offsets), and
    ``demo () int64`` (which demonstration), ``source () int64`` (which frame).
    """

    def __init__(
        self,
        demos: Sequence[Demo],
        speeds: Sequence[float],
        layout: ActionLayout,
        horizon: int,
        *,
        seed: int = 0,
        retime_mode: str = "exact",
        time_sampling: str = "beta",
        history_lag: int = 0,
    ) -> None:
        if not demos:
            raise ValueError("no demonstrations to sample from")
        self.demos = list(demos)
        self.speeds = tuple(float(s) for s in speeds)
        self.layout = layout
        self.horizon = horizon
        self.seed = seed
        self.retime_mode = retime_mode
        self.time_sampling = time_sampling
        self.history_lag = int(history_lag)
        lengths = np.array([len(d.actions) for d in self.demos], dtype=np.float64)
        self._weights = lengths / lengths.sum()

    def __len__(self) -> int:
        # One nominal epoch = one draw per source frame; the step sampler may index beyond it.
        return int(sum(len(d.actions) for d in self.demos))

    def __getitem__(self, index: int) -> dict[str, Any]:
        rng = np.random.default_rng([self.seed, int(index)])
        e = int(rng.choice(len(self.demos), p=self._weights))
        demo = self.demos[e]
        speed = self.speeds[int(rng.integers(len(self.speeds)))]
        r = retime(
            demo.actions, speed, self.layout, rng=rng, mode=self.retime_mode, boundaries=demo.bounds, validate=False
        )
        valid = np.flatnonzero(r.valid)
        j = int(valid[rng.integers(len(valid))])
        chunk = r.actions[j : j + self.horizon]
        n = len(chunk)
        target = np.empty((self.horizon, chunk.shape[1]), dtype=np.float32)
        target[:n] = chunk
        target[n:] = chunk[-1]  # a harmless filler: these steps are masked out of the loss
        mask = np.zeros(self.horizon, dtype=bool)
        mask[:n] = True
        src = int(r.source[j])
        if demo.origins is not None:
            target[:, ORIGIN_COLUMNS] -= demo.origins[src]
        past = past_frame(r.time, j, self.history_lag, len(demo.actions)) if self.history_lag else None
        item = {
            **demo.inputs(src, past),
            "actions": target,
            "action_mask": mask,
            "speed": np.float32(speed),
            "noise": rng.standard_normal(target.shape).astype(np.float32),
            "time": np.float32(sample_time_np(rng, self.time_sampling)),
            "demo": np.int64(e),
            "source": np.int64(src),
        }
        if demo.images:  # drawn last, so a state-only sample's draws are what they always were
            item["shift"] = rng.random((len(demo.images), 2)).astype(np.float32)
        return item


class StepBatchSampler(torch.utils.data.Sampler[list[int]]):
    """Batches of sample indices for steps ``start_step .. steps - 1``, split across DDP ranks.

    Step k's global batch is indices ``k * G .. k * G + G - 1`` (G the global batch); rank r of W takes the r-th of W
    equal slices. The data of a step therefore depends only on k: resuming is exact and 1 or N processes see the same
    global batch.
    """

    def __init__(self, global_batch: int, steps: int, *, start_step: int = 0, rank: int = 0, world_size: int = 1):
        if global_batch % world_size:
            raise ValueError(f"batch size {global_batch} is not divisible by the {world_size} processes")
        self.global_batch = global_batch
        self.local = global_batch // world_size
        self.steps = steps
        self.start_step = start_step
        self.rank = rank

    def __len__(self) -> int:
        return max(0, self.steps - self.start_step)

    def __iter__(self) -> Iterator[list[int]]:
        for k in range(self.start_step, self.steps):
            first = k * self.global_batch + self.rank * self.local
            yield list(range(first, first + self.local))
