"""Lifelong MAPF (`on_target="restart"`) in the evaluation: what an episode record holds, and the recorded results.

A lifelong episode never ends early: it runs `max_steps`, and an agent on its goal at once draws a new one. Its
record holds no CSR, ISR, EL, makespan or SoC (they do not exist there) but POGEMA's `avg_throughput` (all
arrivals / max_steps: POGEMA divides by the step limit, not by the steps taken), `arrivals`, `goals_per_agent`,
`throughput` (arrivals per step taken) and `goal_changes`, each agent's goals over the episode, stored only when
they change as four equal-length integer lists (columns):

    "goal_changes": {"step": [0, 0, 7, ...], "agent": [0, 1, 1, ...], "row": [3, 5, 2, ...], "col": [4, 1, 9, ...]}

entry j: from step `step[j]` on (after that many joint steps; 0 is the reset), agent `agent[j]`'s goal is cell
(`row[j]`, `col[j]`); sorted by step, then agent; step 0 holds every agent's first goal, and every later entry is
one arrival (an agent reached its goal at that step and drew the next), so there are `agents + arrivals` entries.
The goals at step t are, per agent, its last entry with step <= t (`goals_at`). About 13 bytes of JSON per
arrival: a 64-agent, 256-step episode at a throughput of 3 adds about 11 KB to its line.

`recorded_results(suite)` is the hook the tables read for the POGEMA benchmark's own results (RHCR, Follower,
MATS-LP) of a lifelong suite, from `envs.suites.pogema_lifelong`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

LIFELONG = "restart"  # the on_target mode of lifelong MAPF (envs.rules.ON_TARGET_MODES)
CLASSIC_METRICS = ("CSR", "ISR", "EL", "makespan", "SoC")  # what a classic record holds beside `steps`
LIFELONG_METRICS = ("avg_throughput", "arrivals", "goals_per_agent", "throughput")  # a lifelong one's
GOAL_COLUMNS = ("step", "agent", "row", "col")
RECORDED_SHOWN = ("RHCR", "Follower", "MATS-LP")  # the benchmark's methods the tables put beside ours


def is_lifelong(on_target: object) -> bool:
    """Whether records or settings with this `on_target` are lifelong MAPF."""
    return on_target == LIFELONG


class GoalTrack:
    """The goal changes of one episode, built step by step from `info["goals"]` and the env's per-agent count of
    goals reached (`EnvState.reached`): the record's `goal_changes`. An arrival is an entry even where the next
    goal is the same cell (a goal sequence that repeats one)."""

    def __init__(self, first: np.ndarray):
        self._last = np.array(first, dtype=np.int64).reshape(-1, 2)
        self._reached = np.zeros(len(self._last), dtype=np.int64)
        self._steps = 0
        self._rows: list[np.ndarray] = [self._entries(0, np.arange(len(self._last)), self._last)]

    @staticmethod
    def _entries(step: int, agents: np.ndarray, cells: np.ndarray) -> np.ndarray:
        return np.column_stack([np.full(len(agents), step, dtype=np.int64), agents, cells]).astype(np.int64)

    def add(self, goals: np.ndarray, reached: np.ndarray) -> None:
        """The goals after the next step and the goals reached so far: an entry for every agent that arrived."""
        goals = np.asarray(goals, dtype=np.int64).reshape(self._last.shape)
        reached = np.asarray(reached, dtype=np.int64).reshape(self._reached.shape)
        self._steps += 1
        changed = np.flatnonzero((reached != self._reached) | np.any(goals != self._last, axis=1))
        if changed.size:
            self._rows.append(self._entries(self._steps, changed, goals[changed]))
            self._last, self._reached = goals.copy(), reached.copy()

    def changes(self) -> dict[str, list[int]]:
        table = np.concatenate(self._rows)
        return {name: table[:, j].tolist() for j, name in enumerate(GOAL_COLUMNS)}


def goals_at(changes: Mapping[str, Sequence[int]], agents: int, steps: int) -> np.ndarray:
    """(steps + 1, agents, 2): each agent's goal at every step, from a checked `goal_changes`."""
    step, agent = np.asarray(changes["step"], dtype=np.int64), np.asarray(changes["agent"], dtype=np.int64)
    cells = np.column_stack([changes["row"], changes["col"]]).astype(np.int64)
    out = np.zeros((steps + 1, agents, 2), dtype=np.int64)
    for i in range(agents):
        mine = np.flatnonzero(agent == i)
        starts = step[mine]
        index = np.searchsorted(starts, np.arange(steps + 1), side="right") - 1
        out[:, i] = cells[mine][index]
    return out


def arrivals_by_step(changes: Mapping[str, Sequence[int]], steps: int) -> np.ndarray:
    """(steps + 1,): the arrivals in all up to each step (entries after step 0 are arrivals)."""
    step = np.asarray(changes["step"], dtype=np.int64)
    return np.cumsum(np.bincount(step[step > 0], minlength=steps + 1)[: steps + 1])


def arrived_at(changes: Mapping[str, Sequence[int]], agents: int, steps: int) -> np.ndarray:
    """(steps + 1, agents) bool: whether each agent reached a goal at each step (row 0, the reset: none)."""
    out = np.zeros((steps + 1, agents), dtype=bool)
    step, agent = np.asarray(changes["step"], dtype=np.int64), np.asarray(changes["agent"], dtype=np.int64)
    later = step > 0
    out[step[later], agent[later]] = True
    return out


def goal_changes_problem(changes: object, agents: int, steps: int, arrivals: int) -> str:
    """What is wrong with a record's `goal_changes` ("" if nothing): not the four integer columns of equal
    length, a step outside 0..steps, an agent outside 0..agents-1, a negative cell, unsorted, a first goal
    missing, or entries after step 0 that are not the record's `arrivals`."""
    if not isinstance(changes, dict) or sorted(changes) != sorted(GOAL_COLUMNS):
        return "not a dict of the lists " + ", ".join(GOAL_COLUMNS)
    columns = [changes[name] for name in GOAL_COLUMNS]
    if not all(isinstance(c, list) for c in columns) or len({len(c) for c in columns}) != 1:
        return "its lists " + ", ".join(GOAL_COLUMNS) + " must have one length"
    if any(isinstance(v, bool) or not isinstance(v, int) for c in columns for v in c):
        return "its lists must hold integers only"
    step, agent, row, col = (np.asarray(c, dtype=np.int64) for c in columns)
    if step.size != agents + arrivals:
        return f"{step.size} entries, not the {agents} first goals and the {arrivals} arrivals"
    if step.size and not (0 <= step.min() and step.max() <= steps and 0 <= agent.min() and agent.max() < agents):
        return f"a step outside 0..{steps} or an agent outside 0..{agents - 1}"
    if step.size and min(row.min(), col.min()) < 0:
        return "a negative cell"
    order = step * max(agents, 1) + agent
    if np.any(np.diff(order) <= 0) or not np.array_equal(agent[step == 0], np.arange(agents)):
        return "not sorted by step and agent with every agent's first goal at step 0"
    return ""


def metric_fields(on_target: str, metrics: Mapping[str, float], goal_changes: Any = None) -> dict[str, Any]:
    """The metric fields of an episode record: CSR, ISR, EL, makespan, SoC and steps of a classic episode, or the
    lifelong ones (`LIFELONG_METRICS`), steps and `goal_changes` of a lifelong one."""
    m = metrics
    if is_lifelong(on_target):
        return {
            "avg_throughput": float(m["avg_throughput"]),
            "arrivals": int(m["arrivals"]),
            "goals_per_agent": float(m["goals_per_agent"]),
            "throughput": float(m["throughput"]),
            "steps": int(m["steps"]),
            "goal_changes": goal_changes,
        }
    return {
        "CSR": float(m["CSR"]),
        "ISR": float(m["ISR"]),
        "EL": float(m["EL"]),
        "makespan": int(m["makespan"]),
        "SoC": int(m["SoC"]),
        "steps": int(m["steps"]),
    }


def score(record: Mapping[str, Any]) -> tuple[str, float]:
    """The headline number of a record, as the progress bar shows it: ISR, or a lifelong episode's throughput."""
    if is_lifelong(record.get("on_target")):
        return "throughput", float(record["avg_throughput"])
    return "ISR", float(record["ISR"])


# --- the benchmark's recorded results --------------------------------------------------------------------


@dataclass(frozen=True)
class RecordedResult:
    """One instance's result as the POGEMA benchmark recorded it: `map` is our suite's entry index."""

    algorithm: str
    map: int
    agents: int
    avg_throughput: float
    runtime: float  # the benchmark's seconds for the episode


def recorded_results(suite: str, algorithms: Sequence[str] = RECORDED_SHOWN) -> list[RecordedResult]:
    """The benchmark's recorded results of `algorithms` on lifelong suite `suite` (every instance it has), [] for
    a suite the benchmark has no lifelong results of; the tables keep those of the instances an eval ran."""
    from envs.suites import pogema_lifelong

    if suite not in pogema_lifelong.SUITE_NAMES:
        return []
    out = []
    for algorithm in algorithms:
        rows = pogema_lifelong.recorded_lifelong_results(suite, algorithm)
        out += [
            RecordedResult(algorithm, int(m), int(k), float(r.avg_throughput), float(r.runtime))
            for (m, k), r in sorted(rows.items())
        ]
    return out
