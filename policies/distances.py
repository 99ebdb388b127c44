"""BFS distance tables to each agent's goal, computed once per scenario and shared by every policy.

`dist[i, r, c]` is the number of moves from (r, c) to agent i's goal ignoring other agents, or
UNREACHABLE for blocked cells and cells of another component.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from envs.rules import MOVES

UNREACHABLE = np.iinfo(np.int64).max // 4  # large enough to never be a path length, small enough to add


@njit(cache=True)
def _bfs_from(free, goal_r, goal_c, out, queue):
    rows, cols = free.shape
    out[:, :] = UNREACHABLE
    out[goal_r, goal_c] = 0
    queue[0] = goal_r * cols + goal_c
    head, tail = 0, 1
    while head < tail:
        cell = queue[head]
        head += 1
        r, c = cell // cols, cell % cols
        d = out[r, c] + 1
        for a in range(1, 5):
            nr, nc = r + MOVES[a, 0], c + MOVES[a, 1]
            if 0 <= nr < rows and 0 <= nc < cols and free[nr, nc] and out[nr, nc] == UNREACHABLE:
                out[nr, nc] = d
                queue[tail] = nr * cols + nc
                tail += 1


@njit(cache=True)
def distance_tables(free, goals):
    """(n, rows, cols) int64 BFS distances to each of the n goals."""
    rows, cols = free.shape
    n = goals.shape[0]
    out = np.empty((n, rows, cols), dtype=np.int64)
    queue = np.empty(rows * cols, dtype=np.int64)
    for i in range(n):
        _bfs_from(free, goals[i, 0], goals[i, 1], out[i], queue)
    return out


def reference_distance_tables(free: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Plain-Python twin of `distance_tables` (the oracle of its tests)."""
    from collections import deque

    rows, cols = free.shape
    out = np.full((len(goals), rows, cols), UNREACHABLE, dtype=np.int64)
    for i, (gr, gc) in enumerate(goals):
        out[i, gr, gc] = 0
        todo = deque([(int(gr), int(gc))])
        while todo:
            r, c = todo.popleft()
            for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                nr, nc = r + dr, c + dc
                if 0 <= nr < rows and 0 <= nc < cols and free[nr, nc] and out[i, nr, nc] == UNREACHABLE:
                    out[i, nr, nc] = out[i, r, c] + 1
                    todo.append((nr, nc))
    return out


_CACHE: dict[tuple, np.ndarray] = {}
_CACHE_LIMIT = 64


def goal_distances(free: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Cached `distance_tables` (keyed by the map and goals), read-only; what policies and planners call."""
    key = (free.shape, free.tobytes(), np.asarray(goals, dtype=np.int64).tobytes())
    table = _CACHE.get(key)
    if table is None:
        if len(_CACHE) >= _CACHE_LIMIT:
            _CACHE.pop(next(iter(_CACHE)))
        table = distance_tables(np.ascontiguousarray(free), np.ascontiguousarray(goals, dtype=np.int64))
        table.flags.writeable = False
        _CACHE[key] = table
    return table
