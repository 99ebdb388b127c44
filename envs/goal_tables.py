"""BFS distance tables shared by goal cell, for lifelong MAPF at warehouse scale.

With n agents each holding its own (rows, cols) int64 table, 10,000 agents on a 256x256 map need 5 GB
and one BFS per arrival. Here a table belongs to a goal *cell*: agents with the same goal share it, a
table whose cell nobody targets any more stays cached (the warehouse's goals come from a few thousand
task cells, so after a while every goal is a cache hit), and the distances are uint16 (uint32 on maps of
more than 65,535 free cells). Tables no agent needs are evicted least recently released first once the cache
holds `max_bytes`. Memory is then at most max(max_bytes, distinct current goals x map): linear in the
agents at worst, constant on a map with a bounded set of goal cells.

`action_keys` turns the tables into what `policies.pibt.pibt_step` sorts on (its `keys`): each agent's
distance to its goal after each legal action, the same numbers its own table lookup gives.

Planners that need tables beyond each agent's current goal (a window planner's chain of known future goals) ask
`slots_for(cells)`: the slots of any cells' tables, held (never evicted) until the next `slots_for` call; `flat`
is the tables as (slots, rows * cols), what kernels indexing flat cells read.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
from numba import njit

from envs.errors import GridError
from envs.grid_tables import bfs_into
from envs.rules import MOVES

DEFAULT_CACHE_BYTES = 1 << 30  # tables kept for goals nobody targets now, before the oldest are evicted


@njit(cache=True)
def action_keys(tables, slot, moves, num_moves, positions, active, keys):
    """keys[i, a]: agent i's table distance from the cell action a leads to (legal actions only)."""
    for i in range(positions.shape[0]):
        if not active[i]:
            continue
        r0, c0 = positions[i, 0], positions[i, 1]
        table = tables[slot[i]]
        for j in range(num_moves[r0, c0]):
            a = moves[r0, c0, j]
            keys[i, a] = float(table[r0 + MOVES[a, 0], c0 + MOVES[a, 1]])


class GoalDistanceCache:
    """Distance tables per goal cell, shared by the agents aiming at it; `slot[i]` is agent i's table."""

    def __init__(self, free: np.ndarray, goals: np.ndarray, max_bytes: int = DEFAULT_CACHE_BYTES):
        self.free = np.ascontiguousarray(free, dtype=np.bool_)
        rows, cols = self.free.shape
        # a distance is below the number of free cells; the dtype's largest value marks unreachable cells
        small = int(self.free.sum()) <= np.iinfo(np.uint16).max
        self.dtype = np.dtype(np.uint16) if small else np.dtype(np.uint32)
        self.unreachable = int(np.iinfo(np.uint16).max if small else np.iinfo(np.uint32).max)
        self.max_bytes = int(max_bytes)
        n = len(goals)
        first = len(np.unique(np.asarray(goals, dtype=np.int64) @ np.array([cols, 1], dtype=np.int64)))
        self.tables = np.empty((max(16, first + first // 4), rows, cols), dtype=self.dtype)  # no growth at start
        self.used = 0  # tables[:used] hold some cell's distances
        self.slot_of_cell = np.full(rows * cols, -1, dtype=np.int64)
        self.cell_of_slot = np.full(len(self.tables), -1, dtype=np.int64)
        self.refs = np.zeros(len(self.tables), dtype=np.int64)
        self.released: OrderedDict[int, None] = OrderedDict()  # slots nobody aims at, oldest first
        self.slot = np.full(n, -1, dtype=np.int64)
        self.goal_cell = np.full(n, -1, dtype=np.int64)
        self.bfs_runs = 0
        self._queue = np.empty(rows * cols, dtype=np.int64)
        self._held = np.zeros(0, dtype=np.int64)  # the slots the last `slots_for` call holds (one ref each)
        self.update(goals)

    @property
    def flat(self) -> np.ndarray:
        """The tables as (slots, rows * cols): a view, valid until the next call that may add a table."""
        return self.tables.reshape(len(self.tables), -1)

    @property
    def nbytes(self) -> int:
        """Bytes held by the tables (allocated, used or not)."""
        return int(self.tables.nbytes)

    def update(self, goals: np.ndarray) -> None:
        """Point every agent at the table of its goal in `goals` (n, 2), computing the tables new goals need."""
        cols = self.free.shape[1]
        cells = np.asarray(goals, dtype=np.int64) @ np.array([cols, 1], dtype=np.int64)
        for i in np.flatnonzero(cells != self.goal_cell).tolist():
            old = int(self.slot[i])
            if old >= 0:
                self.refs[old] -= 1
                if self.refs[old] == 0:
                    self.released[old] = None
            s = self._table_for(int(cells[i]))
            self.refs[s] += 1
            self.released.pop(s, None)
            self.slot[i], self.goal_cell[i] = s, cells[i]

    def slots_for(self, cells: np.ndarray) -> np.ndarray:
        """The slots (int64, the shape of `cells`) of the tables to the flat cells `cells` (row * cols + col),
        computing missing ones; they stay held (not evicted) until the next `slots_for` call releases them."""
        flat = np.asarray(cells, dtype=np.int64)
        if flat.size and (flat.min() < 0 or flat.max() >= self.free.size or not self.free.flat[flat].all()):
            raise GridError(
                "slots_for needs free cells of the map (flat row * cols + col); got one off it or on a wall"
            )
        wanted = np.unique(flat)
        hits = self.slot_of_cell[wanted]
        hits = hits[hits >= 0]
        for s in hits[self.refs[hits] == 0].tolist():
            self.released.pop(s, None)
        self.refs[hits] += 1  # held first, so computing a missing table cannot evict one of them
        fresh = []
        for cell in wanted[self.slot_of_cell[wanted] < 0].tolist():
            s = self._table_for(cell)
            self.refs[s] += 1
            fresh.append(s)
        self._release(self._held)
        self._held = np.concatenate([hits, np.array(fresh, dtype=np.int64)])
        return self.slot_of_cell[flat]

    def _release(self, slots: np.ndarray) -> None:
        """Drop one reference to each of the distinct `slots`; the ones nobody holds then may be evicted."""
        self.refs[slots] -= 1
        for s in slots[self.refs[slots] == 0].tolist():
            self.released[s] = None

    def _table_for(self, cell: int) -> int:
        s = int(self.slot_of_cell[cell])
        if s >= 0:
            return s
        table_bytes = self.tables[0].nbytes
        if self.released and (self.used + 1) * table_bytes > self.max_bytes:
            s, _ = self.released.popitem(last=False)  # evict the table released longest ago
            self.slot_of_cell[self.cell_of_slot[s]] = -1
        else:
            if self.used == len(self.tables):
                self._grow()
            s = self.used
            self.used += 1
        r, c = divmod(cell, self.free.shape[1])
        bfs_into(self.free, r, c, self.tables[s], self._queue, self.unreachable)
        self.bfs_runs += 1
        self.slot_of_cell[cell], self.cell_of_slot[s] = s, cell
        return s

    def _grow(self) -> None:
        k = len(self.tables)
        extra = max(16, k // 2)
        tables = np.empty((k + extra,) + self.tables.shape[1:], dtype=self.dtype)
        tables[:k] = self.tables
        self.tables = tables
        self.cell_of_slot = np.concatenate([self.cell_of_slot, np.full(extra, -1, dtype=np.int64)])
        self.refs = np.concatenate([self.refs, np.zeros(extra, dtype=np.int64)])
