"""How each failed pick-and-place episode ended: never lifted, dropped away from the place, set down beside it, or
still held when the budget ran out.

``tempovla eval --trace`` keeps, per step, the positions of the task's objects of interest, the hand and the
fingers. For a task whose first goal predicate moves one object onto or into another (``On akita_black_bowl_1
plate_1``), this reads the moved object's path from each failed episode of the log and sorts the episode:

* **not lifted**: the object never rose more than ``--lift`` above where it started;
* **held at the end**: it was lifted and the closed fingers still hold it at the last step (the phase labels of
  ``tempovla phases``: lift, carry or place);
* **set down near the place**: it was let go within ``--near`` of the place's centre in the table's plane, and the
  goal still did not hold (LIBERO's ``On`` asks for the two centres within 3 cm in that plane, in contact);
* **dropped away from the place**: let go farther than ``--near`` from it.

The instructed object and the place come from the task's goal (the simulator is built once per task, not stepped).
Last, the mean and spread of the object's last position relative to the place's, in x and y, over the successes and
over the failures set down near the place: a bias in the placements has a direction.

Usage:  MUJOCO_GL=egl python tools/failure_outcomes.py EVAL.episodes.jsonl|EVAL.json [--policy NAME]
"""

from __future__ import annotations

import argparse
import collections

import numpy as np

OUTCOMES = ("not lifted", "held at the end", "set down near the place", "dropped away from the place")


def outcome(obj: np.ndarray, place: np.ndarray, last_phase: str, lift: float, near: float) -> str:
    """One of :data:`OUTCOMES` for an object path ``(T, 3)``, the place's path and the last step's phase."""
    if obj[:, 2].max() - obj[0, 2] < lift:
        return "not lifted"
    if last_phase in ("lift", "carry", "place"):
        return "held at the end"
    if np.linalg.norm(obj[-1, :2] - place[-1, :2]) <= near:
        return "set down near the place"
    return "dropped away from the place"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", help="a tempovla eval --trace episodes log (*.episodes.jsonl) or its --json results file")
    ap.add_argument(
        "--policy", default=None, help="the policy whose episodes to read (needed when the log holds several)"
    )
    ap.add_argument("--lift", type=float, default=0.03, help="metres of rise that count as lifted")
    ap.add_argument("--near", type=float, default=0.06, help="metres from the place's centre that count as on it")
    args = ap.parse_args()
    for name in ("lift", "near"):
        if not getattr(args, name) > 0:
            raise SystemExit(f"--{name} must be > 0 metres, got {getattr(args, name)}")
    from tempovla.eval.phases import label_phases, phase_runs, policy_episodes, traced_episodes
    from tempovla.sim.env import make_env

    try:
        _, episodes = policy_episodes(traced_episodes(args.log), args.policy)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    failures = [e for e in episodes if not e["success"]]
    untraced = [e for e in failures if "trace" not in e]
    if untraced:
        raise SystemExit(f"{args.log}: {len(untraced)} failed episodes have no trace (run tempovla eval --trace)")
    goals: dict[tuple, tuple[str, str]] = {}
    counts: collections.Counter = collections.Counter()
    last_offsets: dict[str, list[np.ndarray]] = collections.defaultdict(list)
    for e in sorted(episodes, key=lambda e: (e["task"], e["init_state_index"])):
        if "trace" not in e:
            continue
        key = (e["suite"], e["task"])
        if key not in goals:
            with make_env(*key) as env:
                goal = env.goal_predicates[0]
            if len(goal) < 3:
                raise SystemExit(f"task {e['task']}: goal {goal} does not move one object onto another")
            goals[key] = (goal[1], goal[2])
        target, place = goals[key]
        objects = e["trace"]["objects"]
        if f"{target}_pos" not in objects or f"{place}_pos" not in objects:
            raise SystemExit(f"task {e['task']}: the trace keeps {sorted(objects)}, not {target} and {place}")
        obj, where = np.asarray(objects[f"{target}_pos"]), np.asarray(objects[f"{place}_pos"])
        last = obj[-1, :2] - where[-1, :2]
        if e["success"]:
            last_offsets["successes"].append(last)
            continue
        labels = label_phases(e["trace"])
        kind = outcome(obj, where, labels[-1], args.lift, args.near)
        counts[kind] += 1
        if kind == "set down near the place":
            last_offsets[kind].append(last)
        runs = " ".join(f"{p}:{n}" for p, n in phase_runs(labels, min_run=3))
        print(
            f"task {e['task']} state {e['init_state_index']}: {kind}; rose {obj[:, 2].max() - obj[0, 2]:.3f}, "
            f"ends {np.linalg.norm(last):.3f} from {place} and "
            f"{obj[-1, 2] - where[-1, 2]:+.3f} above it; phases {runs}"
        )
    print(f"{len(failures)} failures: " + ", ".join(f"{k} {counts[k]}" for k in OUTCOMES))
    for group, offsets in last_offsets.items():
        xy = np.asarray(offsets)
        mean, std = xy.mean(axis=0), xy.std(axis=0)
        print(
            f"{group} ({len(xy)}): the object's last position minus the place's, x {mean[0]:+.3f} y {mean[1]:+.3f} m "
            f"(std {std[0]:.3f}, {std[1]:.3f})"
        )


if __name__ == "__main__":
    main()
