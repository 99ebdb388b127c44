"""The order of the agent levels in the MAMCTS tree.

The tree decides the agents of its top levels best (they get the most visits), so putting the agents
that are most in each other's way first spends the search where it matters. "index" is the paper's
order (agent 0 first); "conflicts" sorts the active agents by how many other active agents' shortest
paths share a cell with theirs (more first; ties by index). A path here is the agent's cell and the
cells of its shortest path to the goal, other agents ignored, ties broken as the subgoal tracker
breaks them (first lower neighbour in action order up, down, left, right).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from envs.rules import MOVES

ORDERS = ("index", "conflicts")


@njit(cache=True)
def _path_cells(dist_to_goal, r, c, out):
    """Cell ids (r * cols + c) of the shortest path from (r, c) to the goal, start included; returns count."""
    rows, cols = dist_to_goal.shape
    count = 0
    out[count] = r * cols + c
    count += 1
    d = dist_to_goal[r, c]
    while d > 0 and count < out.shape[0]:
        moved = False
        for a in range(1, 5):
            nr, nc = r + MOVES[a, 0], c + MOVES[a, 1]
            if 0 <= nr < rows and 0 <= nc < cols and dist_to_goal[nr, nc] == d - 1:
                r, c, d = nr, nc, d - 1
                out[count] = r * cols + c
                count += 1
                moved = True
                break
        if not moved:
            break
    return count


@njit(cache=True)
def conflict_counts(dist, positions, active):
    """(n,) int64: for each active agent, how many other active agents' paths share a cell with its path."""
    n = positions.shape[0]
    rows, cols = dist.shape[1], dist.shape[2]
    cells = rows * cols
    paths = np.zeros((n, cells), dtype=np.int64)
    lengths = np.zeros(n, dtype=np.int64)
    for i in range(n):
        if active[i]:
            lengths[i] = _path_cells(dist[i], positions[i, 0], positions[i, 1], paths[i])
    mark = np.full(cells, -1, dtype=np.int64)
    counts = np.zeros(n, dtype=np.int64)
    for i in range(n):
        if not active[i]:
            continue
        for k in range(lengths[i]):
            mark[paths[i, k]] = i
        for j in range(n):
            if j == i or not active[j]:
                continue
            for k in range(lengths[j]):
                if mark[paths[j, k]] == i:
                    counts[i] += 1
                    break
    return counts


def agent_order(kind: str, dist: np.ndarray, positions: np.ndarray, active: np.ndarray) -> np.ndarray:
    """(m,) int64: the active agents in tree order for `kind` ("index" or "conflicts")."""
    idx = np.flatnonzero(active).astype(np.int64)
    if kind == "index":
        return idx
    counts = conflict_counts(dist, np.ascontiguousarray(positions, dtype=np.int64), np.ascontiguousarray(active))
    return idx[np.argsort(-counts[idx], kind="stable")]


def reference_conflict_counts(dist: np.ndarray, positions: np.ndarray, active: np.ndarray) -> np.ndarray:
    """Plain-Python twin of `conflict_counts` (sets of cells)."""
    n = len(positions)
    paths: list[set[tuple[int, int]]] = []
    for i in range(n):
        r, c = int(positions[i][0]), int(positions[i][1])
        cells = {(r, c)}
        while active[i] and dist[i, r, c] > 0:
            d = dist[i, r, c]
            r, c = next(
                (r + dr, c + dc)
                for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1))
                if 0 <= r + dr < dist.shape[1] and 0 <= c + dc < dist.shape[2] and dist[i, r + dr, c + dc] == d - 1
            )
            cells.add((r, c))
        paths.append(cells)
    return np.array(
        [
            sum(1 for j in range(n) if j != i and active[j] and paths[i] & paths[j]) if active[i] else 0
            for i in range(n)
        ],
        dtype=np.int64,
    )
