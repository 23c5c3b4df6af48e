"""Human-like pacing for the scripted experts, calibrated against real teleoperation.

A constant-speed robotic expert would make every re-timing result meaningless: the paper's effects come from human
demonstrations with uneven pace, hesitation and corrections. This module gives the experts that texture:

* a per-episode pace (peak command magnitude, acceleration time), drawn once per episode;
* a trapezoid-like speed profile per movement (ramp up over ``accel_steps``, cruise, decelerate proportionally to the
  remaining distance) modulated by a slow log-normal "enthusiasm" process, which produces the per-step speed
  coefficient of variation seen in teleoperation;
* short pauses at waypoints, with lengths drawn from the pauses of the real teleop demos;
* small overshoots past a waypoint followed by a correction back (a direction reversal, as humans do);
* low-pass (Ornstein-Uhlenbeck) noise on the translation and rotation command;
* dwells at the grasp and at the release: a person waits for the hand to stop before switching the gripper, and
  watches the fingers close (or open) and reacts only after they have stopped, so each still time there is the arm's
  or the fingers' own time plus a reaction time (:meth:`EpisodePace.dwell`);
* a per-axis cap on the translation command (:meth:`EpisodePace.cap`), which leaves re-timing headroom (below).

Why the dwells and the caps (the traces and numbers: docs/notes/2026-12-24-testbed-measurements.md):

* re-timing at speed s multiplies a step's command by about s and the OSC controller clips each component at 1, so
  every 1x component above 1/s loses motion that an open-loop replay never makes up, and a re-timed copy closes its
  fingers away from where the 1x demo closed them. A per-axis cap of 0.5 keeps a 2x step inside the controller's
  range.
* the fingers take their own time (the Panda gripper's command moves 0.01 per simulation step: 8 policy steps from
  open to closed) and the arm its own time to brake; a still time that they fill exactly at 1x is halved at 2x, and
  the hand lifts before the fingers have closed. A reaction time at least as long as theirs keeps a 2x grasp.
* even without clipping, a fast wrist turn while the hand translates costs part of the translation at 2x (the OSC's
  translation is linear in its command alone, not under a fast concurrent turn); a turn commanded at 0.2 (0.4 at 2x)
  keeps that loss negligible, hence ``rot_max`` 0.2.

Everything is driven by one ``numpy.random.Generator``, so an episode is a pure function of its seed.

Calibration data: robosuite 1.4 ships real human teleoperation in robomimic format under
``robosuite/models/assets/demonstrations``: ``handover/panda_panda`` (7 bimanual demos, continuous input),
``lift`` (3 keyboard demos, mostly zeros) and ``wipe/panda`` (1 demo, no gripper). :func:`teleop_actions` loads them as
single-arm 7-dim (or 6-dim) streams; :func:`pace_stats` computes the statistics the defaults of :class:`PaceConfig`
were tuned against (see ``docs/testbed.md`` for the side-by-side table).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: Frames whose translation and rotation commands are both below these (action units) count as idle. LIBERO's published
#: statistics drop such frames; we do the same before comparing magnitudes.
IDLE_EPS = (0.02, 0.01)

#: Pause lengths (steps) seen in the real teleop demos: runs of 3 or more idle frames inside the handover, lift and
#: wipe demos (:func:`pause_lengths`), keeping those up to 25 steps; longer ones are one arm of the bimanual task
#: waiting for the other, not hesitation. Experts draw their pauses from this empirical distribution.
TELEOP_PAUSES = (
    (3,) * 12
    + (4, 5, 5, 6, 7, 7, 7, 7, 8, 8, 9, 10, 10, 10, 10, 11, 12, 13, 13, 13, 14, 15, 15, 15, 15)
    + (16,) * 7
    + (17, 19, 22, 23, 24, 25)
)


@dataclass(frozen=True)
class PaceConfig:
    """Distribution of human-like pacing parameters; one :class:`EpisodePace` is drawn per episode.

    Args:
        peak: range of the per-episode peak translation command (action units, 1.0 = 5 cm requested per step).
        accel_steps: range of the steps taken to ramp up to the peak at the start of a movement.
        approach_gain: deceleration gain: near a waypoint the command is ``gain * distance / 0.05 m`` (action units).
        min_command: floor of the translation command while still far from the target (keeps creeping moves alive).
        wobble_sigma: std of the slow log-normal speed modulation (per-step speed variability).
        wobble_tau: correlation time (steps) of that modulation.
        noise_trans: std of the OU noise on the translation command (action units).
        noise_rot: std of the OU noise on the rotation command (action units, 1.0 = 0.5 rad).
        noise_tau: correlation time (steps) of the command noise.
        rot_gain: rotation command per radian of orientation error (action units / rad).
        rot_max: cap of the rotation command (norm); re-timed to 2x it must stay below about 0.4, see above.
        rot_deadband: orientation error (rad) below which no correction is commanded.
        pause_prob: probability of a pause after reaching a waypoint.
        overshoot_prob: probability that a free-space move overshoots its waypoint before correcting.
        overshoot: range of the overshoot distance (m).
        hesitate_prob: probability that a movement starts with a slow, hesitant creep.
        pauses: pause lengths (steps) to draw from.
        axis_cap: the largest translation command per axis (action units); a command above it is scaled down as a
            whole (its direction kept). 0.5 leaves a demo re-timed to 2x inside the controller's [-1, 1].
        grasp_dwell: range of the reaction time (steps) a person stays still after the fingers have closed on an
            object, before lifting.
        release_dwell: the same after the fingers have opened, before pulling away.
        settle_dwell: range of the reaction time (steps) a person stays still after the hand has stopped at a grasp
            or release point, before switching the gripper.
    """

    peak: tuple[float, float] = (0.75, 1.0)
    accel_steps: tuple[int, int] = (5, 12)
    approach_gain: float = 1.1
    min_command: float = 0.12
    wobble_sigma: float = 0.22
    wobble_tau: float = 12.0
    noise_trans: float = 0.07
    noise_rot: float = 0.05
    noise_tau: float = 20.0
    rot_gain: float = 1.6
    rot_max: float = 0.2
    rot_deadband: float = 0.07
    pause_prob: float = 0.25
    overshoot_prob: float = 0.3
    overshoot: tuple[float, float] = (0.015, 0.04)
    hesitate_prob: float = 0.2
    pauses: tuple[int, ...] = field(default=TELEOP_PAUSES)
    axis_cap: float = 0.5
    grasp_dwell: tuple[int, int] = (10, 18)
    release_dwell: tuple[int, int] = (8, 14)
    settle_dwell: tuple[int, int] = (4, 8)

    def __post_init__(self) -> None:
        if not 0.0 < self.peak[0] <= self.peak[1] <= 1.0:
            raise ValueError(f"peak range must satisfy 0 < lo <= hi <= 1, got {self.peak}")
        if not 1 <= self.accel_steps[0] <= self.accel_steps[1]:
            raise ValueError(f"accel_steps range must satisfy 1 <= lo <= hi, got {self.accel_steps}")
        for name in ("pause_prob", "overshoot_prob", "hesitate_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if not self.pauses or min(self.pauses) < 1:
            raise ValueError("pauses must be a non-empty tuple of positive step counts")
        if not 0.0 < self.axis_cap <= 1.0:
            raise ValueError(f"axis_cap must be in (0, 1], got {self.axis_cap}")
        for name in ("grasp_dwell", "release_dwell", "settle_dwell"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"{name} range must satisfy 0 <= lo <= hi, got {getattr(self, name)}")

    def sample(self, rng: np.random.Generator) -> EpisodePace:
        """Draw one episode's pace."""
        return EpisodePace(
            config=self,
            rng=rng,
            peak=float(rng.uniform(*self.peak)),
            accel_steps=int(rng.integers(self.accel_steps[0], self.accel_steps[1] + 1)),
        )


#: Pace used to generate the shipped datasets (the defaults above).
HUMAN_PACE = PaceConfig()


class _OU:
    """Discrete Ornstein-Uhlenbeck process with stationary std ``sigma`` and correlation time ``tau`` (steps)."""

    def __init__(self, rng: np.random.Generator, dim: int, sigma: float, tau: float) -> None:
        self.rng, self.sigma = rng, sigma
        self.phi = float(np.exp(-1.0 / max(tau, 1e-6)))
        self.x = rng.normal(0.0, sigma, dim) if sigma > 0 else np.zeros(dim)

    def __call__(self) -> np.ndarray:
        if self.sigma > 0:
            self.x = self.phi * self.x + np.sqrt(1 - self.phi**2) * self.rng.normal(0.0, self.sigma, self.x.shape)
        return self.x


class EpisodePace:
    """The pacing state of one episode: speed profile, noise processes and discrete decisions."""

    def __init__(self, config: PaceConfig, rng: np.random.Generator, peak: float, accel_steps: int) -> None:
        self.config, self.rng, self.peak, self.accel_steps = config, rng, peak, accel_steps
        self._wobble = _OU(rng, 1, config.wobble_sigma, config.wobble_tau)
        self._trans = _OU(rng, 3, config.noise_trans, config.noise_tau)
        self._rot = _OU(rng, 3, config.noise_rot, config.noise_tau)

    # ------------------------------------------------------------------------------------------- per-step commands
    def speed(self, step_in_move: int, distance: float, scale: float = 1.0, hesitant: bool = False) -> float:
        """Translation command magnitude (action units) ``step_in_move`` steps into a move, ``distance`` m away."""
        c = self.config
        ramp = min(1.0, (step_in_move + 1) / self.accel_steps)
        cruise = self.peak * scale * float(np.exp(self._wobble()[0] - 0.5 * c.wobble_sigma**2))
        if hesitant:
            cruise *= 0.45
        brake = c.approach_gain * distance / 0.05
        return float(np.clip(min(cruise * ramp, max(brake, c.min_command * min(1.0, distance / 0.01))), 0.0, 1.0))

    def trans_noise(self, magnitude: float) -> np.ndarray:
        """Command noise on translation, proportional to how fast the hand moves (a still hand does not jitter)."""
        return self._trans() * (0.3 + magnitude)

    def rot_noise(self, magnitude: float) -> np.ndarray:
        """Command noise on rotation. A hand on a 6-DoF teleop device always twists a little while it moves, so the
        noise stays well above the segmentation's rotation threshold for the whole move (no mode flicker)."""
        return self._rot() * (0.75 + 0.25 * magnitude)

    def rotation(self, error_rotvec: np.ndarray) -> np.ndarray:
        """Rotation command (action units) for an orientation error (axis-angle, rad), capped."""
        err = np.asarray(error_rotvec, dtype=np.float64)
        size = float(np.linalg.norm(err))
        # a person does not notice a few degrees of tilt: only the error beyond a dead band is corrected, so the
        # command noise is not cancelled step by step (which would also kill the rotation channel's magnitude)
        if size <= self.config.rot_deadband:
            return np.zeros(3)
        cmd = self.config.rot_gain * err * (1.0 - self.config.rot_deadband / size)
        n = float(np.linalg.norm(cmd))
        return cmd * (self.config.rot_max / n) if n > self.config.rot_max else cmd

    def cap(self, command: np.ndarray) -> np.ndarray:
        """A translation command scaled down as a whole so that no axis exceeds ``axis_cap`` (direction kept)."""
        v = np.asarray(command, dtype=np.float64)
        peak = float(np.abs(v).max()) if v.size else 0.0
        return v * (self.config.axis_cap / peak) if peak > self.config.axis_cap else v

    # ----------------------------------------------------------------------------------------- discrete decisions
    def dwell(self, kind: str) -> int:
        """Reaction time (steps): after the fingers have stopped (``kind`` ``"grasp"`` or ``"release"``) or after the
        hand has stopped at a grasp or release point (``"settle"``)."""
        ranges = {"grasp": self.config.grasp_dwell, "release": self.config.release_dwell}
        ranges["settle"] = self.config.settle_dwell
        if kind not in ranges:
            raise ValueError(f"unknown dwell kind {kind!r}; valid kinds: {', '.join(ranges)}")
        lo, hi = ranges[kind]
        return int(self.rng.integers(lo, hi + 1))

    def pause_length(self) -> int:
        """0 (no pause) or a pause length drawn from the teleop pauses."""
        if self.rng.random() >= self.config.pause_prob:
            return 0
        return int(self.rng.choice(self.config.pauses))

    def overshoot(self) -> float:
        """0 or an overshoot distance (m) for the next free-space move."""
        if self.rng.random() >= self.config.overshoot_prob:
            return 0.0
        return float(self.rng.uniform(*self.config.overshoot))

    def hesitant(self) -> bool:
        return bool(self.rng.random() < self.config.hesitate_prob)


# ------------------------------------------------------------------------------------------------------ calibration
def teleop_dir() -> Path:
    """Folder of robosuite's bundled human demonstrations."""
    import robosuite

    return Path(os.path.dirname(robosuite.__file__)) / "models" / "assets" / "demonstrations"


TELEOP_FILES = {
    "handover": "handover/panda_panda/demo.hdf5",
    "lift": "lift/demo.hdf5",
    "wipe": "wipe/panda/demo.hdf5",
}


def teleop_actions(name: str) -> list[np.ndarray]:
    """Real teleop actions of one bundled robosuite dataset as single-arm ``(T, 7)`` streams.

    The bimanual handover demos give two streams each (one per arm); wipe has no gripper column, a constant open
    gripper (-1) is appended so all streams share the LIBERO layout.
    """
    import h5py

    path = teleop_dir() / TELEOP_FILES[name]
    out: list[np.ndarray] = []
    with h5py.File(path, "r") as f:
        for key in sorted(f["data"], key=lambda k: int(k.split("_")[-1])):
            a = np.asarray(f["data"][key]["actions"], dtype=np.float64)
            if a.shape[1] == 14:
                out += [a[:, :7], a[:, 7:]]
            elif a.shape[1] == 6:
                out.append(np.concatenate([a, -np.ones((len(a), 1))], axis=1))
            else:
                out.append(a[:, :7])
    return out


def idle_mask(actions: np.ndarray) -> np.ndarray:
    """``(T,)`` bool: frames whose translation and rotation commands are both below :data:`IDLE_EPS`."""
    a = np.asarray(actions)
    return (np.linalg.norm(a[:, :3], axis=1) <= IDLE_EPS[0]) & (np.linalg.norm(a[:, 3:6], axis=1) <= IDLE_EPS[1])


def pause_lengths(actions: np.ndarray, min_len: int = 3) -> list[int]:
    """Lengths of runs of idle frames of at least ``min_len`` steps (the first and last runs excluded)."""
    idle = idle_mask(actions)
    runs: list[int] = []
    n = 0
    for i, v in enumerate(idle):
        if v:
            n += 1
        else:
            if n >= min_len and n != i:  # a run that started at frame 0 is the operator getting ready, not a pause
                runs.append(n)
            n = 0
    return runs


def pace_stats(episodes: Iterable[np.ndarray]) -> dict[str, float]:
    """Pace statistics of a set of 7-dim (LIBERO layout) action streams.

    Returns a flat dict: episode count, mean episode length, segments per demo and mean segment length
    (``tempovla.retime.segment`` with its defaults), fraction of idle frames, per-step translation speed CV over moving
    frames (mean of per-episode CVs), mean pause length, and with idle frames dropped: per-dim std of translation
    (``std_x/y/z``) and rotation (``std_rx/ry/rz``), 1st / 99th percentile of the translation components, and the
    1st / 99th percentile of the rotation components.
    """
    from tempovla.retime import ActionLayout, segment

    layout = ActionLayout.preset("libero")
    eps = [np.asarray(e, dtype=np.float64) for e in episodes]
    if not eps:
        raise ValueError("pace_stats needs at least one episode")
    nseg, seglen, cvs, pauses = [], [], [], []
    for a in eps:
        b = segment(a, layout)
        nseg.append(len(b) - 1)
        seglen.extend(np.diff(b).tolist())
        mov = ~idle_mask(a)
        sp = np.linalg.norm(a[mov, :3], axis=1)
        if len(sp) > 1 and sp.mean() > 0:
            cvs.append(float(sp.std() / sp.mean()))
        pauses += pause_lengths(a)
    cat = np.concatenate(eps)
    active = cat[~idle_mask(cat)]
    std = active[:, :6].std(axis=0)
    tr = active[:, :3].ravel()
    rot = active[:, 3:6].ravel()
    return {
        "episodes": float(len(eps)),
        "episode_length": float(np.mean([len(a) for a in eps])),
        "segments_per_demo": float(np.mean(nseg)),
        "segment_length": float(np.mean(seglen)),
        "idle_fraction": float(1.0 - len(active) / len(cat)),
        "speed_cv": float(np.mean(cvs)) if cvs else float("nan"),
        "pause_length": float(np.mean(pauses)) if pauses else 0.0,
        "std_x": float(std[0]),
        "std_y": float(std[1]),
        "std_z": float(std[2]),
        "std_rx": float(std[3]),
        "std_ry": float(std[4]),
        "std_rz": float(std[5]),
        "trans_p1": float(np.percentile(tr, 1)),
        "trans_p99": float(np.percentile(tr, 99)),
        "rot_p1": float(np.percentile(rot, 1)),
        "rot_p99": float(np.percentile(rot, 99)),
    }


#: Published LIBERO statistics the issue gives as targets (libero_spatial, idle frames dropped; segment figures from the
#: paper, Section 4.1).
LIBERO_TARGETS = {
    "segments_per_demo": (4.5, 7.5),
    "segment_length": (20.0, 55.0),
    "episode_length": (110.0, 260.0),
    "std_x": 0.41,
    "std_y": 0.35,
    "std_z": 0.51,
    "std_rx": 0.037,
    "std_ry": 0.072,
    "std_rz": 0.058,
    "trans_p1": -0.75,
    "trans_p99": 0.93,
}
