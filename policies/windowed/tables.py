"""Distance tables for `windowed`: one BFS table per goal cell, computed once and kept while the map lasts, and the
agents' goal chains (current goal, then any known future goals) as the compiled search reads them."""

from __future__ import annotations

import numpy as np

from envs.grid_tables import distance_tables


class GoalTables:
    """BFS distances (flat, capped at the number of cells so sums never overflow) to goal cells, by slot.

    Lifelong MAPF draws goals from a few thousand cells at most on the maps it is played on, so each cell's
    table is computed the first time it is a goal and kept; past `capacity` tables the cache starts over.
    """

    def __init__(self, free: np.ndarray, capacity: int = 4096):
        self.free = np.ascontiguousarray(free, dtype=np.bool_)
        self.cells = self.free.size
        self.capacity = max(1, min(capacity, self.cells))
        self.table = np.zeros((self.capacity, self.cells), dtype=np.int64)
        self._slot: dict[int, int] = {}

    def slots(self, flat: np.ndarray) -> np.ndarray:
        """The slots (same shape as `flat`) of the tables to the flat goal cells `flat`, computing missing ones."""
        wanted = [int(c) for c in np.unique(flat)]
        missing = [c for c in wanted if c not in self._slot]
        if len(self._slot) + len(missing) > self.capacity:
            self._slot.clear()
            missing = wanted
        if missing:
            cols = self.free.shape[1]
            sources = np.array([[c // cols, c % cols] for c in missing], dtype=np.int64)
            fresh = np.minimum(distance_tables(self.free, sources).reshape(len(missing), -1), self.cells)
            for c, row in zip(missing, fresh):
                slot = len(self._slot)
                self._slot[c] = slot
                self.table[slot] = row
        lookup = self._slot
        return np.array([lookup[int(c)] for c in flat.ravel()], dtype=np.int64).reshape(flat.shape)


def goal_chains(tables: GoalTables, chain_cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(goals, slots, tails, count) of the agents' goal chains `chain_cells` (n, K, 2): flat goal cells (n, K),
    their table slots (n, K), tails[i, k] = the distance from goal k along the rest of the chain (n, K), and
    each chain's length (n,)."""
    n, k = chain_cells.shape[:2]
    cols = tables.free.shape[1]
    goals = (chain_cells[..., 0] * cols + chain_cells[..., 1]).astype(np.int64)
    slots = tables.slots(goals)
    legs = np.zeros((n, k), dtype=np.int64)  # legs[i, j] = dist(goal j, goal j + 1)
    for j in range(k - 1):
        legs[:, j] = tables.table[slots[:, j + 1], goals[:, j]]
    tails = np.ascontiguousarray(np.cumsum(legs[:, ::-1], axis=1)[:, ::-1])
    return goals, slots, tails, np.full(n, k, dtype=np.int64)
