"""Which of a scene's look-alike objects the hand went to in each evaluated episode: the instructed one or another.

libero_spatial's scenes hold two black bowls, and the instruction names one by where it stands; a policy that fails
may have gone for the wrong one, or reached the right one and failed to pick it up. For every episode of a
``tempovla eval`` episodes log this replays the episode's initial state (LIBERO's fixed state
``init_state_index`` of its task), reads the starting positions of the objects whose names contain ``--match``,
and finds the one the hand's path came nearest to in the table's plane. The instructed object is the first
object of the task's first goal predicate (``On akita_black_bowl_1 plate_1``).

Usage:  MUJOCO_GL=egl python tools/reached_objects.py EVAL.episodes.jsonl|EVAL.json [--match black_bowl] [--policy NAME]

Prints per failed episode the task, the state and each look-alike's closest approach in metres, then the count of
successes and failures that went nearest the instructed object and another one.
"""

from __future__ import annotations

import argparse
import collections

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", help="a tempovla eval episodes log (*.episodes.jsonl) or its --json results file")
    ap.add_argument("--match", default="black_bowl", help="part of the look-alike objects' names")
    ap.add_argument(
        "--policy", default=None, help="the policy whose episodes to read (needed when the log holds several)"
    )
    args = ap.parse_args()
    from tempovla.eval.episodes_log import read_records
    from tempovla.eval.phases import policy_episodes
    from tempovla.sim.env import init_states, make_env

    try:
        _, episodes = policy_episodes(read_records(args.log), args.policy)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    by_task = collections.defaultdict(list)
    for e in episodes:
        by_task[(e["suite"], e["task"])].append(e)
    counts: collections.Counter = collections.Counter()
    for (suite, task), eps in sorted(by_task.items()):
        env = make_env(suite, task)
        try:
            target = env.goal_predicates[0][1]
            states = init_states(suite, task)
            for e in eps:
                obs = env.reset(states[e["init_state_index"]])
                starts = {
                    k[: -len("_pos")]: np.asarray(v)[:2]
                    for k, v in obs.items()
                    if args.match in k and k.endswith("_pos") and not k.endswith("_to_eef_pos")
                }
                if target not in starts:
                    raise SystemExit(f"task {task}: the instructed object {target!r} does not match {args.match!r}")
                path = np.asarray(e["path"])[:, :2]
                closest = {name: float(np.linalg.norm(path - xy, axis=1).min()) for name, xy in starts.items()}
                nearest = "instructed" if min(closest, key=closest.get) == target else "another"
                counts[("success" if e["success"] else "failure", nearest)] += 1
                if not e["success"]:
                    near = ", ".join(f"{n} {d:.3f}" for n, d in sorted(closest.items()))
                    print(f"task {task} state {e['init_state_index']}: instructed {target}; closest approach {near}")
        finally:
            env.close()
    for outcome in ("success", "failure"):
        print(
            f"{outcome}: nearest the instructed object {counts[(outcome, 'instructed')]}, "
            f"another one {counts[(outcome, 'another')]}"
        )


if __name__ == "__main__":
    main()
