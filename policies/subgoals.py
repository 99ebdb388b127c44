"""The paper's subgoals: the cell two steps ahead on each agent's own shortest path, tracked step by step.

Subgoal MAMCTS rewards an agent (r_subgoal) for stepping onto its subgoal. Our reading of the paper
("the cell located two steps away from the agent along the shortest path (considering cells occupied
by other agents as traversable). The subgoal is recalculated each time the agent reaches it or moves
2 steps away from it"):

- The subgoal of an agent at cell p is found by walking `SUBGOAL_STEPS` (2) moves down the BFS
  distance table of its goal (`envs.grid_tables.goal_distances`, other agents ignored), or fewer if
  the goal is closer (an agent 1 step from its goal, or on it, has its goal as subgoal).
- Tie-breaking is deterministic: at each of the two moves, the first neighbour in action order
  (up, down, left, right, i.e. `envs.rules.MOVES[1:]`) whose distance is one less.
- After every joint step, each active agent that stands on its subgoal *hits* it (unless that cell is
  its goal: reaching the goal is rewarded as r_target, not r_subgoal) and gets a new subgoal from its
  cell; an agent at distance >= 2 from its subgoal ("moved 2 steps away") gets a new one too; an agent
  at distance 1 keeps it. For a threshold of 2 the Manhattan and the BFS distance agree (both are 0
  on the cell and 1 exactly on its free neighbours), so the reading does not depend on which.
  Recomputing from the cell where the subgoal was computed gives the same subgoal back, so an agent
  that waits keeps its subgoal in effect.
- Finished agents (inactive) are left alone.

The tracker state is one (n, 2) int64 array of subgoal cells; the search copies it with the rest of
the simulated state. Compiled kernels (`subgoal_of`, tabulated for every agent and cell by
`subgoal_table`, then `init_subgoals` and `update_subgoals` over that table) are what the search calls; the `reference_*` twins are their plain-Python oracle, and `SubgoalTracker` is
the Python-edge object a planner keeps between real steps.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from envs.grid_tables import UNREACHABLE, goal_distances
from envs.rules import MOVES

SUBGOAL_STEPS = 2  # how far ahead on the shortest path the subgoal lies (the paper's choice)
RECOMPUTE_DISTANCE = 2  # a subgoal this far (Manhattan = BFS here) from its agent is recomputed


@njit(cache=True)
def subgoal_of(dist_to_goal: np.ndarray, r: int, c: int) -> tuple[int, int]:
    """The cell `SUBGOAL_STEPS` moves from (r, c) down `dist_to_goal` ((rows, cols) BFS table of one goal)."""
    rows, cols = dist_to_goal.shape
    for _ in range(SUBGOAL_STEPS):
        d = dist_to_goal[r, c]
        if d == 0 or d >= UNREACHABLE:
            break
        for a in range(1, 5):
            nr, nc = r + MOVES[a, 0], c + MOVES[a, 1]
            if 0 <= nr < rows and 0 <= nc < cols and dist_to_goal[nr, nc] == d - 1:
                r, c = nr, nc
                break
    return r, c


@njit(cache=True)
def subgoal_table(dist: np.ndarray) -> np.ndarray:
    """(n, rows, cols, 2) int64: `subgoal_of` for every agent and cell, so the tracker's update is a lookup."""
    n, rows, cols = dist.shape
    table = np.zeros((n, rows, cols, 2), dtype=np.int64)
    for i in range(n):
        for r in range(rows):
            for c in range(cols):
                sr, sc = subgoal_of(dist[i], r, c)
                table[i, r, c, 0] = sr
                table[i, r, c, 1] = sc
    return table


@njit(cache=True)
def init_subgoals(table: np.ndarray, positions: np.ndarray, subgoals: np.ndarray) -> None:
    """Fill `subgoals` (n, 2) with every agent's subgoal from `positions` (n, 2); `table` from `subgoal_table`."""
    for i in range(positions.shape[0]):
        subgoals[i, 0] = table[i, positions[i, 0], positions[i, 1], 0]
        subgoals[i, 1] = table[i, positions[i, 0], positions[i, 1], 1]


@njit(cache=True, inline="always")
def update_subgoals(
    table: np.ndarray,
    goals: np.ndarray,
    positions: np.ndarray,
    active: np.ndarray,
    subgoals: np.ndarray,
    hit: np.ndarray,
) -> int:
    """After a joint step: mark in `hit` (n,) the active agents on their (non-goal) subgoal, renew subgoals
    that were hit or are >= RECOMPUTE_DISTANCE away (from `table`, see `subgoal_table`); returns the hits."""
    hits = 0
    for i in range(positions.shape[0]):
        hit[i] = False
        if not active[i]:
            continue
        r, c = positions[i, 0], positions[i, 1]
        gap = abs(r - subgoals[i, 0]) + abs(c - subgoals[i, 1])
        if gap == 0:
            if r != goals[i, 0] or c != goals[i, 1]:
                hit[i] = True
                hits += 1
        elif gap < RECOMPUTE_DISTANCE:
            continue
        subgoals[i, 0] = table[i, r, c, 0]
        subgoals[i, 1] = table[i, r, c, 1]
    return hits


_TABLES: dict[int, tuple[np.ndarray, np.ndarray]] = {}
_TABLES_LIMIT = 64


def cached_subgoal_table(dist: np.ndarray) -> np.ndarray:
    """`subgoal_table(dist)`, cached by the identity of a read-only `dist` (as goal_distances returns it)."""
    hit = _TABLES.get(id(dist))
    if hit is not None and hit[0] is dist:
        return hit[1]
    table = subgoal_table(np.ascontiguousarray(dist, dtype=np.int64))
    if not dist.flags.writeable:
        table.flags.writeable = False
        if len(_TABLES) >= _TABLES_LIMIT:
            _TABLES.pop(next(iter(_TABLES)))
        _TABLES[id(dist)] = (dist, table)
    return table


# --- the plain-Python oracle ------------------------------------------------------------------------


def reference_subgoal_of(dist_to_goal: np.ndarray, cell: tuple[int, int]) -> tuple[int, int]:
    """Plain-Python twin of `subgoal_of`: walk down the table, first lower neighbour in action order."""
    rows, cols = dist_to_goal.shape
    r, c = int(cell[0]), int(cell[1])
    for _ in range(SUBGOAL_STEPS):
        d = int(dist_to_goal[r, c])
        if d == 0 or d >= UNREACHABLE:
            break
        lower = [
            (r + dr, c + dc)
            for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1))
            if 0 <= r + dr < rows and 0 <= c + dc < cols and dist_to_goal[r + dr, c + dc] == d - 1
        ]
        r, c = lower[0]
    return r, c


def reference_update_subgoals(
    dist: np.ndarray, goals: np.ndarray, positions: np.ndarray, active: np.ndarray, subgoals: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Plain-Python twin of `update_subgoals`: returns new `(subgoals, hit)` without touching the inputs."""
    new = np.array(subgoals, dtype=np.int64).copy()
    hit = np.zeros(len(positions), dtype=bool)
    for i, (r, c) in enumerate(np.asarray(positions).tolist()):
        if not active[i]:
            continue
        gap = abs(r - int(new[i, 0])) + abs(c - int(new[i, 1]))
        if gap == 1:
            continue
        hit[i] = gap == 0 and (r, c) != (int(goals[i][0]), int(goals[i][1]))
        new[i] = reference_subgoal_of(dist[i], (r, c))
    return new, hit


# --- the Python edge ----------------------------------------------------------------------------------


class SubgoalTracker:
    """Every agent's current subgoal over a real episode; `subgoals` is what a planner's search starts from."""

    def __init__(self, free: np.ndarray, goals: np.ndarray):
        self.goals = np.ascontiguousarray(goals, dtype=np.int64)
        self.dist = goal_distances(free, self.goals)
        self.table = cached_subgoal_table(self.dist)  # (n, rows, cols, 2) int64
        self.subgoals = np.zeros_like(self.goals)  # (n, 2) int64
        self._hit = np.zeros(len(self.goals), dtype=bool)

    def reset(self, positions: np.ndarray) -> np.ndarray:
        """Start an episode at `positions`; returns the subgoals."""
        init_subgoals(self.table, np.ascontiguousarray(positions, dtype=np.int64), self.subgoals)
        return self.subgoals

    def update(self, positions: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Apply the rule after a real step to `positions`/`active`; returns which agents hit their subgoal."""
        update_subgoals(
            self.table,
            self.goals,
            np.ascontiguousarray(positions, dtype=np.int64),
            np.ascontiguousarray(active, dtype=np.bool_),
            self.subgoals,
            self._hit,
        )
        return self._hit.copy()
