"""LIBERO's released demonstration layout: one HDF5 file per task, ``<TASK_NAME>_demo.hdf5``, as LIBERO's
``scripts/create_dataset.py`` writes it (and the files on its hub are)::

    data/                  attrs: problem_info (JSON: problem_name, domain_name, language_instruction),
                           bddl_file_name, env_args (JSON: type, env_name, problem_name, bddl_file, env_kwargs),
                           macros_image_convention ("opengl"), num_demos, total
      demo_i/              attrs: num_samples, init_state (= states[0]), model_file (the scene XML)
        actions            (T, 7)
        states             (T, nq + nv + 1)  MuJoCo's flattened state (time, qpos, qvel): LiberoEnv.get_sim_state
        robot_states       (T, 9)            gripper qpos, eef position, eef quaternion
        rewards, dones     (T,) uint8        0 but the last step's 1
        obs/agentview_rgb, obs/eye_in_hand_rgb   (T, 128, 128, 3) uint8, robosuite's render (upside down)
        obs/ee_pos (T, 3), ee_ori (T, 3) axis-angle, ee_states (T, 6), gripper_states (T, 2), joint_states (T, 7)

:func:`tempovla.data.read_episodes` recognises such a file by ``problem_info`` and gives episodes whose attributes
carry ``language_instruction``, ``problem_name``, ``bddl_file_name``, ``env_args`` and ``obs_names = "libero"`` (the
naming of :mod:`tempovla.data.obs_names`); ``robot_states`` go to the episode's ``extras``.

One quirk of LIBERO's own script, kept in mind by whoever compares: it records ``obs[j]`` *after* executing
``actions[j]`` (and drops the first 5 steps), while ``states[j]`` is the state *before* it. :func:`write_libero_release`
writes every array at the same step (our demos' convention: observation and state before the action).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tempovla.common import atomic_path
from tempovla.data.obs_names import libero_obs, raw_from_tempovla, robot_states

#: What marks a released file: the ``data`` group's ``problem_info`` attribute.
MARKER = "problem_info"
BDDL_ROOT = "libero/libero/bddl_files"
#: robosuite's image convention the released files were rendered under (its ``macros.IMAGE_CONVENTION`` default).
IMAGE_CONVENTION = "opengl"


def is_release_attrs(attrs: dict[str, Any]) -> bool:
    """Whether a file's ``data`` attributes are those of LIBERO's released layout."""
    return MARKER in attrs


def release_attrs(file_attrs: dict[str, Any], path: Path) -> dict[str, Any]:
    """The episode attributes of a released file: its own, plus ``language_instruction``, ``problem_name``,
    ``domain_name`` from ``problem_info`` and ``obs_names = "libero"`` (a malformed ``problem_info`` is a one-line
    ``ValueError``)."""
    try:
        info = json.loads(file_attrs[MARKER])
    except (TypeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: data attribute problem_info is not JSON ({exc})") from None
    out = dict(file_attrs)
    # LIBERO's own reader joins the instruction (older files store it as a list of words)
    instruction = info.get("language_instruction", "")
    out["language_instruction"] = "".join(instruction) if isinstance(instruction, list) else str(instruction)
    out["problem_name"] = str(info.get("problem_name", ""))
    out["domain_name"] = str(info.get("domain_name", ""))
    out["obs_names"] = "libero"
    return out


def _task_name(ep: Any) -> str:
    attrs = ep.attrs
    if attrs.get("task_name"):
        return str(attrs["task_name"])
    if attrs.get("bddl_file_name"):
        return Path(str(attrs["bddl_file_name"])).stem
    raise ValueError(f"episode {ep.name!r} names no task (task_name or bddl_file_name attribute)")


def _env_args(ep: Any) -> dict[str, Any]:
    env_args = ep.attrs.get("env_args") or {}
    if isinstance(env_args, str):
        env_args = json.loads(env_args)
    return dict(env_args)


def release_obs(ep: Any) -> dict[str, np.ndarray]:
    """One episode's released-layout observations: already so named (``obs_names == "libero"``), or computed from a
    tempovla demo's raw keys (``robot0_eef_pos``, ``robot0_eef_quat``, ``robot0_gripper_qpos``; ``joint_states`` only
    when it has ``robot0_joint_pos``) and upright cameras (turned back to robosuite's render)."""
    if ep.attrs.get("obs_names") == "libero":
        return dict(ep.obs)
    missing = [k for k in ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos") if k not in ep.obs]
    if missing:
        raise ValueError(f"episode {ep.name!r} has no obs/{missing[0]} (read it with its observations)")
    return libero_obs(raw_from_tempovla(ep.obs))


def write_libero_release(
    path: str | os.PathLike,
    episodes: Sequence[Any],
    *,
    problem_info: dict[str, Any] | None = None,
    compression: str | None = "gzip",
) -> Path:
    """Write one task's episodes as a file of LIBERO's released layout, atomically (a temporary name, then a rename).

    Args:
        path: the file (LIBERO names it ``<TASK_NAME>_demo.hdf5``).
        episodes: ``tempovla.data.Episode`` objects of one task with simulator ``states`` and their observations
            (``tempovla generate`` output read with ``load_obs=True``, or released-layout episodes).
        problem_info: ``problem_name`` / ``domain_name`` of the task's BDDL file (LIBERO's
            ``BDDLUtils.get_problem_info``); default the episodes' own, else ``""`` / ``"robosuite"``.

    Raises:
        ValueError: one line naming the episode: no episodes, several tasks, no states, missing observations.
    """
    import h5py

    if not episodes:
        raise ValueError("no episodes to write")
    first = episodes[0]
    names = {_task_name(ep) for ep in episodes}
    if len(names) > 1:
        raise ValueError(f"episodes of several tasks ({', '.join(sorted(names))}); a released file holds one task")
    task = names.pop()
    env_args = _env_args(first)
    kwargs = dict(env_args.get("env_kwargs", {}))
    # tempovla's own keys (suite, task_index) are not LIBERO's: a reader finds the task from the BDDL file name
    for key in ("suite", "task_index"):
        kwargs.pop(key, None)
    bddl = str(first.attrs.get("bddl_file_name") or f"{BDDL_ROOT}/{kwargs.get('bddl_file_name', task + '.bddl')}")
    kwargs["bddl_file_name"] = bddl
    info = {
        "problem_name": str(first.attrs.get("problem_name", "")),
        "domain_name": str(first.attrs.get("domain_name") or "robosuite"),
        **(problem_info or {}),
        "language_instruction": str(first.attrs.get("language_instruction", "")),
    }
    env_meta = {
        "type": 1,
        "env_name": env_args.get("env_name", task),
        "problem_name": info["problem_name"],
        "bddl_file": bddl,
        "env_kwargs": kwargs,
    }
    path = Path(path)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            data = f.create_group("data")
            total = 0
            for i, ep in enumerate(episodes):
                if ep.states is None or not len(ep.states):
                    raise ValueError(f"episode {ep.name!r} has no simulator states (a released file needs them)")
                obs = release_obs(ep)
                grp = data.create_group(f"demo_{i}")
                t = len(ep.actions)
                grp.create_dataset("actions", data=np.asarray(ep.actions, np.float64), compression=compression)
                grp.create_dataset("states", data=np.asarray(ep.states, np.float64), compression=compression)
                if "robot_states" in ep.extras:
                    rs = np.asarray(ep.extras["robot_states"])
                else:
                    rs = robot_states(raw_from_tempovla(ep.obs))
                grp.create_dataset("robot_states", data=rs, compression=compression)
                flags = np.zeros(t, dtype=np.uint8)
                flags[-1] = 1  # LIBERO's: a kept demo succeeds at its last step
                for key in ("rewards", "dones"):
                    grp.create_dataset(key, data=flags, compression=compression)
                for key, arr in obs.items():
                    grp.create_dataset(f"obs/{key}", data=arr, compression=compression)
                grp.attrs["num_samples"] = t
                grp.attrs["init_state"] = np.asarray(ep.states[0], np.float64)
                total += t
            data.attrs["problem_info"] = json.dumps(info)
            data.attrs["bddl_file_name"] = bddl
            data.attrs["env_args"] = json.dumps(env_meta)
            data.attrs["macros_image_convention"] = IMAGE_CONVENTION
            data.attrs["num_demos"] = len(episodes)
            data.attrs["total"] = total
    return path


def release_file_name(ep: Any) -> str:
    """The file name LIBERO gives a task's demonstrations: ``<TASK_NAME>_demo.hdf5``."""
    return f"{_task_name(ep)}_demo.hdf5"
