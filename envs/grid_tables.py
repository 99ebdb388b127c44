"""Facts of a grid the search, the policies and the generators share: BFS distances, move tables, legal moves.

Each compiled (or vectorised) table has its slow, obviously correct plain-Python twin beside it, the
oracle of its tests (tests/test_grid_tables.py).

- `distance_tables(free, sources)`: `dist[k, r, c]` is the number of 4-connected moves between (r, c)
  and source k, other agents ignored, or `UNREACHABLE` for blocked cells and cells of another
  component. With the goals as sources it is every policy's heuristic (`goal_distances` caches it per
  map and goals); with starts and goals it gives the cooperative generator its shortest-path cells.
- `move_table(free)`: per cell, the actions that stay on free cells, wait first, in action order.
- `legal_actions(free, positions)`: per agent, which of the five actions stay on the grid and free.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
from numba import njit

from envs.errors import GridError
from envs.rules import MOVES, NUM_ACTIONS

UNREACHABLE = np.iinfo(np.int64).max // 4  # large enough to never be a path length, small enough to add


# --- BFS distance tables -------------------------------------------------------------------------


@njit(cache=True)
def bfs_into(free, source_r, source_c, out, queue, unreachable):
    """BFS distances from (source_r, source_c) into `out` (rows, cols; any integer dtype that holds them),
    `unreachable` on blocked cells and other components; `queue` is (rows * cols,) int64 scratch."""
    rows, cols = free.shape
    out[:, :] = unreachable
    out[source_r, source_c] = 0
    queue[0] = source_r * cols + source_c
    head, tail = 0, 1
    while head < tail:
        cell = queue[head]
        head += 1
        r, c = cell // cols, cell % cols
        d = out[r, c] + 1
        for a in range(1, 5):
            nr, nc = r + MOVES[a, 0], c + MOVES[a, 1]
            if 0 <= nr < rows and 0 <= nc < cols and free[nr, nc] and out[nr, nc] == unreachable:
                out[nr, nc] = d
                queue[tail] = nr * cols + nc
                tail += 1


def distance_tables(free: Any, sources: Any) -> np.ndarray:
    """(k, rows, cols) int64 BFS distances from each of the k (row, col) sources, UNREACHABLE elsewhere.

    `free`: a (rows, cols) bool-like map; `sources`: k (row, col) integer cells on it (any sequence or
    array, converted). Anything else is a `GridError` before the compiled BFS sees it.
    """
    grid = np.asarray(free)
    if grid.ndim != 2 or grid.dtype.kind not in "biu":
        raise GridError(
            f"distance_tables needs a (rows, cols) bool map, got a {grid.dtype} array of shape {grid.shape}"
        )
    cells = np.asarray(sources)
    if cells.size == 0:
        cells = cells.reshape(0, 2)
    if cells.ndim != 2 or cells.shape[1] != 2 or cells.dtype.kind not in "iu":
        raise GridError(
            f"distance_tables needs (k, 2) integer source cells, got a {cells.dtype} array of shape {cells.shape}"
        )
    rows, cols = grid.shape
    off = (cells[:, 0] < 0) | (cells[:, 0] >= rows) | (cells[:, 1] < 0) | (cells[:, 1] >= cols)
    if off.any():
        raise GridError(f"source cell {tuple(cells[off][0].tolist())} is off the {rows}x{cols} map")
    return _distance_tables(np.ascontiguousarray(grid, dtype=np.bool_), np.ascontiguousarray(cells, dtype=np.int64))


@njit(cache=True)
def _distance_tables(free, sources):
    """The compiled BFS of `distance_tables`: C-contiguous (rows, cols) bool `free`, (k, 2) int64 `sources`."""
    rows, cols = free.shape
    n = sources.shape[0]
    out = np.empty((n, rows, cols), dtype=np.int64)
    queue = np.empty(rows * cols, dtype=np.int64)
    for i in range(n):
        bfs_into(free, sources[i, 0], sources[i, 1], out[i], queue, UNREACHABLE)
    return out


def reference_distance_tables(free: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """Plain-Python twin of `distance_tables` (the oracle of its tests)."""
    rows, cols = free.shape
    out = np.full((len(sources), rows, cols), UNREACHABLE, dtype=np.int64)
    for i, (sr, sc) in enumerate(sources):
        out[i, sr, sc] = 0
        todo = deque([(int(sr), int(sc))])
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
    """Cached `distance_tables` to the goals (keyed by the map and goals), read-only; what policies and planners call."""
    key = (free.shape, free.tobytes(), np.asarray(goals, dtype=np.int64).tobytes())
    table = _CACHE.get(key)
    if table is None:
        if len(_CACHE) >= _CACHE_LIMIT:
            _CACHE.pop(next(iter(_CACHE)))
        table = distance_tables(free, goals)
        table.flags.writeable = False
        _CACHE[key] = table
    return table


class GoalDistances:
    """BFS distance tables to each agent's current goal, refreshed row by row as goals change (lifelong MAPF,
    where an arrival changes one agent's goal and the other n - 1 tables stay)."""

    def __init__(self, free: np.ndarray, goals: np.ndarray):
        self.free = np.ascontiguousarray(free, dtype=np.bool_)
        self.goals = np.array(goals, dtype=np.int64)
        self.table = distance_tables(self.free, self.goals)
        self._queue = np.empty(self.free.size, dtype=np.int64)

    def update(self, goals: np.ndarray) -> np.ndarray:
        """The (n, rows, cols) tables for `goals` (cells of this map), recomputing the rows whose goal changed."""
        _refresh_tables(self.free, np.asarray(goals, dtype=np.int64), self.goals, self.table, self._queue)
        return self.table


@njit(cache=True)
def _refresh_tables(free, goals, known, table, queue):
    """BFS again for every agent whose goal differs from the one its table was made for."""
    for i in range(goals.shape[0]):
        if goals[i, 0] != known[i, 0] or goals[i, 1] != known[i, 1]:
            bfs_into(free, goals[i, 0], goals[i, 1], table[i], queue, UNREACHABLE)
            known[i, 0], known[i, 1] = goals[i, 0], goals[i, 1]


# --- move table ------------------------------------------------------------------------------------


@njit(cache=True)
def fill_move_table(free, moves, num_moves):
    """moves[r, c, :num_moves[r, c]]: the actions from (r, c) that stay on free cells, wait first, in action order."""
    rows, cols = free.shape
    for r in range(rows):
        for c in range(cols):
            moves[r, c, 0] = 0
            k = 1
            for a in range(1, NUM_ACTIONS):
                nr, nc = r + MOVES[a, 0], c + MOVES[a, 1]
                if 0 <= nr < rows and 0 <= nc < cols and free[nr, nc]:
                    moves[r, c, k] = a
                    k += 1
            num_moves[r, c] = k


def move_table(free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The move table of a grid (`fill_move_table`): moves (rows, cols, 5) int64, num_moves (rows, cols) int64."""
    rows, cols = free.shape
    moves, num_moves = np.zeros((rows, cols, NUM_ACTIONS), np.int64), np.zeros((rows, cols), np.int64)
    fill_move_table(np.ascontiguousarray(free, dtype=np.bool_), moves, num_moves)
    return moves, num_moves


def reference_move_table(free: np.ndarray) -> list[list[list[int]]]:
    """Plain-Python twin of `move_table`: table[r][c] is the list of actions from (r, c) onto free cells, wait first."""
    rows, cols = free.shape
    table = []
    for r in range(rows):
        row = []
        for c in range(cols):
            actions = [0]
            for a, (dr, dc) in enumerate(((-1, 0), (1, 0), (0, -1), (0, 1)), start=1):
                if 0 <= r + dr < rows and 0 <= c + dc < cols and free[r + dr, c + dc]:
                    actions.append(a)
            row.append(actions)
        table.append(row)
    return table


# --- legal-move mask -------------------------------------------------------------------------------


def legal_actions(free: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """(n, 5) bool for positions (n, 2): each action's target cell is on the grid and free; wait is always legal.

    Other agents do not make a move illegal; the collision rule settles those.
    """
    rows, cols = free.shape
    targets = positions[:, None, :] + MOVES[None, :, :]  # (n, 5, 2)
    inside = (targets[..., 0] >= 0) & (targets[..., 0] < rows) & (targets[..., 1] >= 0) & (targets[..., 1] < cols)
    r = np.clip(targets[..., 0], 0, rows - 1)
    c = np.clip(targets[..., 1], 0, cols - 1)
    legal = inside & free[r, c]
    legal[:, 0] = True
    return legal


def reference_legal_actions(free: np.ndarray, positions: np.ndarray) -> list[list[bool]]:
    """Plain-Python twin of `legal_actions`."""
    rows, cols = free.shape
    mask = []
    for r, c in positions:
        row = [True]
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            nr, nc = int(r) + dr, int(c) + dc
            row.append(0 <= nr < rows and 0 <= nc < cols and bool(free[nr, nc]))
        mask.append(row)
    return mask
