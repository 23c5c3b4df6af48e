"""Absolute end-effector targets from recorded demonstrations: where the hand was at the next step.

A delta action asks OSC_POSE to move by an increment from wherever the hand is; the soft default controller realises
about a quarter of it per step, and the demonstrator's closed loop makes up for the lag. A re-timed delta action
therefore under-shoots, the more the faster. An absolute target names the pose itself: executed by a controller
that tracks it (the ``track`` presets of :mod:`tempovla.sim.controller`), a lag is not integrated into the path.

The target of step ``t`` is the pose of the controller's frame at the next recorded state, ``t + 1``, read exactly
by setting each recorded MuJoCo state and asking the controller (:meth:`~tempovla.sim.env.LiberoEnv.eef_pose`);
the last step, which has no next state, holds the last pose. Orientations are unit quaternions ``(x, y, z, w)`` in
the hemisphere of :data:`DOWN_QUAT` (the hand pointing down), so the targets are continuous in time and across
demonstrations; the layout is ``eef_absolute_quat`` (:mod:`tempovla.retime.layout`), which VSTA re-times by
interpolating along the path. The gripper command is kept as it was.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tempovla.retime.rotations import matrix_to_quat

#: The action layout of absolute targets (position, quaternion x y z w, gripper).
ABSOLUTE_LAYOUT = "eef_absolute_quat"
#: The controller frame's orientation with the hand pointing down at yaw 0, as a quaternion (x, y, z, w): the
#: hemisphere every target quaternion is put in (its sign is otherwise arbitrary).
DOWN_QUAT = matrix_to_quat(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))


def controller_poses(env: Any, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(positions (T, 3), rotations (T, 3, 3))`` of the controller's frame at each recorded MuJoCo state."""
    sim = env.raw.sim
    pos = np.zeros((len(states), 3))
    rot = np.zeros((len(states), 3, 3))
    for t, state in enumerate(np.asarray(states, dtype=np.float64)):
        sim.set_state_from_flattened(state)
        sim.forward()
        pos[t], rot[t] = env.eef_pose()
    return pos, rot


def hemisphere(quats: np.ndarray, reference: np.ndarray = DOWN_QUAT) -> np.ndarray:
    """Each quaternion of ``(T, 4)`` with its sign chosen to lie in the hemisphere of ``reference`` (q and -q are
    one rotation): continuous targets for a regression, the same sign for the same pose in every demonstration."""
    q = np.asarray(quats, dtype=np.float64)
    return np.where((q @ np.asarray(reference, dtype=np.float64))[:, None] < 0, -q, q)


def absolute_actions(positions: np.ndarray, rotations: np.ndarray, gripper: np.ndarray) -> np.ndarray:
    """``(T, 8)`` absolute targets: the pose at the next state (the last step holds the last pose), as position and
    quaternion (x, y, z, w), then the step's gripper command.

    Raises:
        ValueError: the lengths differ, or there are no steps.
    """
    positions, rotations = np.asarray(positions, np.float64), np.asarray(rotations, np.float64)
    gripper = np.asarray(gripper, np.float64).reshape(-1)
    if not len(positions) or len(positions) != len(rotations) or len(positions) != len(gripper):
        raise ValueError(
            f"absolute_actions needs one pose per step and one gripper command per step, got {len(positions)} "
            f"positions, {len(rotations)} rotations, {len(gripper)} commands"
        )
    nxt = np.concatenate([np.arange(1, len(positions)), [len(positions) - 1]])
    quats = hemisphere(np.array([matrix_to_quat(r) for r in rotations[nxt]]))
    return np.concatenate([positions[nxt], quats, gripper[:, None]], axis=1)


def absolute_dataset(source: str | os.PathLike, out: str | os.PathLike, *, progress: bool = True) -> list[Path]:
    """Write a copy of a ``tempovla generate`` dataset (a file or a folder of them) into the folder ``out`` with
    absolute targets as its actions (:func:`absolute_actions`); everything else is copied as it is (observations,
    states, each demonstration's attributes), the delta actions are kept as ``delta_actions`` and the file
    attribute ``layout`` becomes :data:`ABSOLUTE_LAYOUT`. Each file is written under a temporary name and renamed,
    so an interrupted run leaves no half-written file; files already in ``out`` are kept (a rerun resumes).

    Raises:
        ValueError: no HDF5 files in ``source``, ``out`` is ``source``, a file without simulator states, or one
            whose actions are not LIBERO's delta layout.
    """
    import shutil

    import h5py

    from tempovla.common import atomic_path
    from tempovla.sim.env import make_env

    src = Path(source)
    files: Sequence[Path] = sorted(src.glob("*.hdf5")) if src.is_dir() else [src]
    if not files or not all(f.is_file() for f in files):
        raise ValueError(f"no HDF5 demonstrations at {src}")
    out_dir = Path(out)
    if out_dir.resolve() == (src if src.is_dir() else src.parent).resolve():
        raise ValueError(f"--out {out_dir} is where the demonstrations are: give another folder")
    written = []
    for n, path in enumerate(files, start=1):
        target = out_dir / path.name
        if target.exists():
            written.append(target)
            continue
        t0 = time.perf_counter()
        with atomic_path(target) as tmp:
            shutil.copyfile(path, tmp)
            with h5py.File(tmp, "r+") as f:
                data = f["data"]
                layout = data.attrs.get("layout", "libero")
                if layout != "libero":
                    raise ValueError(f"{path}: actions of layout {layout!r}, expected LIBERO's delta layout 'libero'")
                demos = list(data)
                if any("states" not in data[d] for d in demos):
                    raise ValueError(f"{path}: no simulator states to read the hand's poses from")
                with make_env(str(data.attrs["suite"]), int(data.attrs["task_index"])) as env:
                    for name in demos:
                        grp = data[name]
                        delta = np.asarray(grp["actions"])
                        pos, rot = controller_poses(env, np.asarray(grp["states"]))
                        del grp["actions"]
                        grp.create_dataset("actions", data=absolute_actions(pos, rot, delta[:, -1]), compression="gzip")
                        grp.create_dataset("delta_actions", data=delta, compression="gzip")
                data.attrs["layout"] = ABSOLUTE_LAYOUT
                data.attrs["targets"] = "the controller frame's pose at the next recorded state (tempovla.sim.targets)"
        written.append(target)
        if progress:
            print(f"[{n}/{len(files)}] {target.name}: {len(demos)} demos in {time.perf_counter() - t0:.1f} s")
    return written
