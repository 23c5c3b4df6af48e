"""Where the time and the failures go: an episode's trace split into task phases, compared across speeds.

``tempovla eval --trace`` keeps, per step, the hand's position, the finger width, the gripper command, the objects of
interest and the simulator's clock (:class:`~tempovla.control.rollout.RolloutConfig`). Here each step gets one of
:data:`PHASES` by the rules of :func:`label_phases`, which read the objects' poses: this is measurement, not control,
so it may read what no robot has. Then, per condition against a reference condition (1x):

* **time**: per phase, the simulated seconds and policy steps, over the episodes that succeeded in both conditions
  from the same initial state (paired), and the speed-up each phase realised. A phase whose time does not shrink
  with the commanded speed is bound by something the speed does not scale: the fingers close at their own rate
  (``finger_s``, the seconds the fingers were moving), or the controller lags the request (``gap_mm``, the mean
  requested-minus-realised motion per step).
* **failures**: for each episode that failed where the reference succeeded from the same state, the phase it departed
  from the reference in (:func:`departure`): the last phase the two episodes shared before their phase sequences
  parted.

Pure functions of plain dicts and numpy; the plot needs matplotlib.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tempovla.control.context import OPEN_WIDTH

#: The phases a step can be in, in the order a pick-and-place goes through them.
PHASES = ("transit", "approach", "grasp", "lift", "carry", "place", "release")
#: Seconds of one policy step at LIBERO's 20 Hz control, for a trace without the simulator's clock.
STEP_S = 1.0 / 20


@dataclass(frozen=True)
class PhaseRules:
    """The thresholds of :func:`label_phases` (metres, per environment step where it says so).

    Attributes:
        far: an empty hand within this distance of an object of interest is approaching it.
        near: an object within this distance of a hand commanded closed is held.
        finger_eps: the fingers are moving when their width changes by more than this in one step.
        empty_width: fingers closed narrower than this hold nothing.
        lift: a held object less than this above where it was grasped is being lifted.
        descent: a held object going down faster than this per step (over ``window`` steps) is being placed.
        window: steps over which the vertical motion is measured.
        min_run: for :func:`departure`, runs of fewer steps are merged into the run before them (a one-step
            flicker between two phases is not a phase).
    """

    far: float = 0.15
    near: float = 0.07
    finger_eps: float = 0.0004
    empty_width: float = 0.0025
    lift: float = 0.04
    descent: float = 0.0015
    window: int = 3
    min_run: int = 3

    def __post_init__(self) -> None:
        if not 0 < self.near < self.far:
            raise ValueError(f"phase rules need 0 < near < far, got near={self.near}, far={self.far}")
        if self.window < 1 or self.min_run < 1:
            raise ValueError(f"window and min_run must be >= 1, got {self.window} and {self.min_run}")
        if not 0 < self.empty_width < OPEN_WIDTH:
            raise ValueError(f"empty_width must lie in (0, {OPEN_WIDTH}), got {self.empty_width}")


def check_trace(trace: Mapping) -> int:
    """The number of steps of a trace; a one-line ``ValueError`` naming the field whose length is off."""
    steps = len(trace["command"])
    for key in ("eef", "width"):
        if len(trace[key]) != steps + 1:
            raise ValueError(f"trace field {key!r} has {len(trace[key])} entries, expected {steps + 1} (steps + 1)")
    for key, path in trace.get("objects", {}).items():
        if len(path) != steps + 1:
            raise ValueError(f"trace object {key!r} has {len(path)} entries, expected {steps + 1} (steps + 1)")
    if "sim_time" in trace and len(trace["sim_time"]) != steps + 1:
        raise ValueError(f"trace field 'sim_time' has {len(trace['sim_time'])} entries, expected {steps + 1}")
    return steps


def label_phases(trace: Mapping, rules: PhaseRules = PhaseRules()) -> list[str]:
    """One phase of :data:`PHASES` per step of ``trace``, read from the state after the step and its command.

    Rules, in order (LIBERO's gripper command: > 0 closes):

    1. The fingers move (width change above ``finger_eps``) within ``far`` of an object: ``grasp`` when the command
       closes, ``release`` when it opens. Fingers moving in free space are not contact.
    2. The command closes, the fingers are wider than ``empty_width`` and the nearest object is within ``near``:
       that object is held: ``place`` while it goes down faster than ``descent`` a step, ``lift`` while it is less
       than ``lift`` above its height when this hold began, ``carry`` otherwise.
    3. An empty hand within ``far`` of an object: ``approach``; farther from every object: ``transit``.

    A trace without objects has no approach, hold or contact to read: every step is ``transit``.
    """
    steps = check_trace(trace)
    eef = np.asarray(trace["eef"], dtype=np.float64).reshape(steps + 1, 3)
    width = np.asarray(trace["width"], dtype=np.float64)
    command = np.asarray(trace["command"], dtype=np.float64)
    objects = trace.get("objects") or {}
    if not objects:
        return ["transit"] * steps
    pos = np.stack([np.asarray(v, dtype=np.float64).reshape(steps + 1, 3) for v in objects.values()], axis=1)
    dist = np.linalg.norm(pos - eef[:, None, :], axis=2)  # (steps + 1, objects)
    labels: list[str] = []
    held_from: tuple[int, float] | None = None  # (object, its height when this hold began)
    for t in range(steps):
        i = t + 1
        nearest = int(np.argmin(dist[i]))
        closing = command[t] > 0
        if abs(width[i] - width[i - 1]) > rules.finger_eps and dist[i, nearest] <= rules.far:
            labels.append("grasp" if closing else "release")
            held_from = None
            continue
        if closing and width[i] > rules.empty_width and dist[i, nearest] <= rules.near:
            if held_from is None or held_from[0] != nearest:
                held_from = (nearest, float(pos[i - 1, nearest, 2]))  # its height before this step moved it
            z = pos[:, nearest, 2]
            fall = (z[max(i - rules.window, 0)] - z[i]) / min(rules.window, i)
            if fall > rules.descent:
                labels.append("place")
            elif z[i] - held_from[1] < rules.lift:
                labels.append("lift")
            else:
                labels.append("carry")
            continue
        held_from = None
        labels.append("approach" if dist[i, nearest] <= rules.far else "transit")
    return labels


def step_seconds(trace: Mapping) -> np.ndarray:
    """The simulated seconds of each step: the simulator's clock where the trace has it, else :data:`STEP_S`."""
    steps = check_trace(trace)
    if "sim_time" in trace:
        return np.diff(np.asarray(trace["sim_time"], dtype=np.float64))
    return np.full(steps, STEP_S)


def phase_runs(labels: Sequence[str], min_run: int = 1) -> list[tuple[str, int]]:
    """Run-length encoding ``[(phase, steps), ...]``; a run shorter than ``min_run`` joins the run before it (the
    first run, the one after it), and neighbouring runs of one phase are merged."""
    runs: list[list] = []
    for label in labels:
        if runs and runs[-1][0] == label:
            runs[-1][1] += 1
        else:
            runs.append([label, 1])
    merged: list[list] = []
    for phase, n in runs:
        if merged and (n < min_run or merged[-1][0] == phase):
            merged[-1][1] += n
        else:
            merged.append([phase, n])
    if len(merged) > 1 and merged[0][1] < min_run:  # a short first run joins the second
        merged[1][1] += merged[0][1]
        merged.pop(0)
    return [(p, n) for p, n in merged]


def departure(labels: Sequence[str], reference: Sequence[str], min_run: int = 3) -> str:
    """The phase an episode departed from its reference in: the last phase of the longest common prefix of their
    phase sequences (:func:`phase_runs`); the episode's first phase if they differ from the start. An episode whose
    sequence is the reference's, or a prefix of it, departed in its own last phase (it stalled, or the last phase
    failed)."""
    mine = [p for p, _ in phase_runs(labels, min_run)]
    ref = [p for p, _ in phase_runs(reference, min_run)]
    if not mine:
        return "none"
    common = 0
    while common < min(len(mine), len(ref)) and mine[common] == ref[common]:
        common += 1
    return mine[common - 1] if common else mine[0]


def episode_phases(record: Mapping, rules: PhaseRules = PhaseRules()) -> dict:
    """One traced episode's phase split: per phase ``seconds``, ``steps``, ``finger_s`` (seconds with the fingers
    moving) and ``gap_mm`` (the summed controller gap, mm), plus the step ``labels``."""
    trace = record["trace"]
    labels = label_phases(trace, rules)
    secs = step_seconds(trace)
    width = np.asarray(trace["width"], dtype=np.float64)
    moving = np.abs(np.diff(width)) > rules.finger_eps
    gap = np.asarray(trace["gap_pos"], dtype=np.float64) * 1000.0
    out = {p: {"seconds": 0.0, "steps": 0, "finger_s": 0.0, "gap_mm": 0.0} for p in PHASES}
    for t, phase in enumerate(labels):
        cell = out[phase]
        cell["seconds"] += float(secs[t])
        cell["steps"] += 1
        cell["finger_s"] += float(secs[t]) if moving[t] else 0.0
        cell["gap_mm"] += float(gap[t]) if t < len(gap) else 0.0
    return {"phases": out, "labels": labels}


def _pair_key(record: Mapping) -> tuple:
    return record["suite"], int(record["task"]), int(record["init_state_index"])


def policy_episodes(episodes: Iterable[Mapping], policy: str | None = None) -> tuple[str, list]:
    """``(policy, its episodes)``: those of ``policy``, or of the only policy the episodes hold when it is None.

    Raises:
        ValueError: several policies and none chosen, or none of ``policy``'s (naming the ones there are).
    """
    episodes = list(episodes)
    names = sorted({e["policy"] for e in episodes})
    if policy is None:
        if len(names) != 1:
            raise ValueError(f"the episodes hold {len(names)} policies ({', '.join(names)}): choose one with --policy")
        policy = names[0]
    elif policy not in names:
        raise ValueError(f"no episodes of policy {policy!r}; the episodes hold {', '.join(names) or 'none'}")
    return policy, [e for e in episodes if e["policy"] == policy]


def phase_report(
    episodes: Iterable[Mapping],
    *,
    reference: str = "fixed:1",
    policy: str | None = None,
    rules: PhaseRules = PhaseRules(),
) -> dict:
    """Per condition of one policy, the time per phase against ``reference`` and the phase each failure departed in.

    Returns a plain dict: ``policy``, ``reference``, ``untraced`` (episodes without a trace, left out) and
    ``conditions``, one entry per condition in the order first seen: ``episodes``, ``successes``, ``pairs`` (both
    succeeded from one state), ``time`` (per phase, means over the pairs: ``seconds``, ``steps``, ``finger_s``,
    ``gap_mm_per_step``, ``reference_seconds`` and ``speedup``, reference seconds over these), ``total_seconds`` /
    ``reference_total_seconds`` over the pairs, and ``departures`` (per phase, the failures whose reference
    episode succeeded) with ``both_failed``.

    Raises:
        ValueError: no traced episode of the policy, several policies and none chosen, or no reference episodes.
    """
    policy, mine = policy_episodes(episodes, policy)
    traced = [e for e in mine if e.get("trace")]
    if not traced:
        raise ValueError(f"no episode of {policy!r} has a trace: evaluate with tempovla eval --trace")
    by_condition: dict[str, dict[tuple, dict]] = defaultdict(dict)
    for e in traced:
        by_condition[e["condition"]][_pair_key(e)] = {"record": e, **episode_phases(e, rules)}
    if reference not in by_condition:
        raise ValueError(
            f"no traced episodes at the reference condition {reference!r}; conditions: {', '.join(by_condition)}"
        )
    ref = by_condition[reference]
    conditions = {}
    for cond, eps in by_condition.items():
        pairs = [k for k, v in eps.items() if v["record"]["success"] and k in ref and ref[k]["record"]["success"]]
        time = {}
        for phase in PHASES:
            cells = [eps[k]["phases"][phase] for k in pairs]
            ref_cells = [ref[k]["phases"][phase] for k in pairs]
            n = len(pairs) or 1
            seconds = sum(c["seconds"] for c in cells) / n
            ref_seconds = sum(c["seconds"] for c in ref_cells) / n
            steps = sum(c["steps"] for c in cells)
            time[phase] = {
                "seconds": seconds,
                "steps": steps / n,
                "finger_s": sum(c["finger_s"] for c in cells) / n,
                "gap_mm_per_step": sum(c["gap_mm"] for c in cells) / steps if steps else None,
                "reference_seconds": ref_seconds,
                "speedup": ref_seconds / seconds if seconds > 0 else None,
            }
        departures: Counter = Counter()
        both_failed = 0
        for k, v in eps.items():
            if v["record"]["success"] or k not in ref:
                continue
            if ref[k]["record"]["success"]:
                departures[departure(v["labels"], ref[k]["labels"], rules.min_run)] += 1
            else:
                both_failed += 1
        conditions[cond] = {
            "episodes": len(eps),
            "successes": sum(bool(v["record"]["success"]) for v in eps.values()),
            "pairs": len(pairs),
            "time": time,
            "total_seconds": sum(t["seconds"] for t in time.values()),
            "reference_total_seconds": sum(t["reference_seconds"] for t in time.values()),
            "departures": {p: departures[p] for p in PHASES if departures[p]},
            "both_failed": both_failed,
        }
    return {"policy": policy, "reference": reference, "untraced": len(mine) - len(traced), "conditions": conditions}


def phase_table(report: Mapping) -> str:
    """The report as Markdown: per condition, seconds per phase (with the speed-up over the reference), then the
    phases the failures departed in."""
    lines = [
        f"Phases of {report['policy']!r} against {report['reference']} (simulated s per episode, means over the "
        "pairs that succeeded in both; speed-up over the reference in parentheses)",
        "",
        "| condition | pairs | " + " | ".join(PHASES) + " | total |",
        "|---|---|" + "---|" * (len(PHASES) + 1),
    ]
    for cond, c in report["conditions"].items():
        cells = []
        for phase in PHASES:
            t = c["time"][phase]
            up = f" ({t['speedup']:.2f}x)" if t["speedup"] else ""
            cells.append(f"{t['seconds']:.2f}{up}")
        total = c["total_seconds"]
        up = f" ({c['reference_total_seconds'] / total:.2f}x)" if total > 0 else ""
        lines.append(f"| {cond} | {c['pairs']} | " + " | ".join(cells) + f" | {total:.2f}{up} |")
    lines += ["", "| condition | " + " | ".join(f"{p}: finger s / gap mm" for p in PHASES) + " |"]
    lines.append("|---|" + "---|" * len(PHASES))
    for cond, c in report["conditions"].items():
        cells = []
        for phase in PHASES:
            t = c["time"][phase]
            gap = f"{t['gap_mm_per_step']:.1f}" if t["gap_mm_per_step"] is not None else "-"
            cells.append(f"{t['finger_s']:.2f} / {gap}")
        lines.append(f"| {cond} | " + " | ".join(cells) + " |")
    lines += ["", "| condition | successes | failures (reference succeeded) by departure phase | both failed |"]
    lines.append("|---|---|---|---|")
    for cond, c in report["conditions"].items():
        dep = ", ".join(f"{p} {n}" for p, n in c["departures"].items()) or "none"
        lines.append(f"| {cond} | {c['successes']} of {c['episodes']} | {dep} | {c['both_failed']} |")
    if report["untraced"]:
        lines += ["", f"{report['untraced']} episodes of the policy had no trace and are left out."]
    return "\n".join(lines)


def plot_phase_time(report: Mapping, path: str | Path) -> Path:
    """Stacked bars: simulated seconds per phase for each condition (the paired means of :func:`phase_report`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds = list(report["conditions"])
    fig, ax = plt.subplots(figsize=(1.6 + 1.1 * len(conds), 3.6))
    bottom = np.zeros(len(conds))
    colours = plt.get_cmap("tab10")
    for j, phase in enumerate(PHASES):
        vals = np.array([report["conditions"][c]["time"][phase]["seconds"] for c in conds])
        ax.bar(conds, vals, bottom=bottom, label=phase, color=colours(j))
        bottom += vals
    ax.set_ylabel("simulated s per episode (paired successes)")
    ax.set_title(f"time per phase: {report['policy']}")
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def traced_episodes(*paths: str | Path) -> list[dict]:
    """The episode records of episodes logs (``*.episodes.jsonl``), or of the logs beside results JSONs (the JSON
    itself leaves the traces out), together: a 1x row of one ``tempovla eval`` and the fast rows of another. The same
    episode (policy, condition, task, initial state) in two of them is a one-line ``ValueError``."""
    from tempovla.eval.episodes_log import read_records

    records: list[dict] = []
    seen: dict[tuple, Path] = {}
    for path in map(Path, paths):
        if path.suffix == ".json":
            path = path.with_name(path.stem + ".episodes.jsonl")
        if not path.is_file():
            raise ValueError(f"no episodes log at {path}: tempovla eval --trace writes one beside its --json")
        for record in read_records(path):
            key = tuple(record.get(k) for k in ("policy", "condition", "suite", "task", "init_state_index"))
            if key in seen:
                raise ValueError(f"episode {key} is in both {seen[key]} and {path}: give each episode once")
            seen[key] = path
            records.append(record)
    return records
