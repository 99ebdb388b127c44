"""The agents' goal chains (current goal, then any known future goals) as `windowed`'s compiled search reads them,
over the project's one cache of BFS tables per goal cell (`envs.goal_tables.GoalDistanceCache`)."""

from __future__ import annotations

import numpy as np

from envs.goal_tables import GoalDistanceCache


def goal_chains(
    cache: GoalDistanceCache, chain_cells: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(goals, slots, tails, count) of the agents' goal chains `chain_cells` (n, K, 2): flat goal cells (n, K),
    their table slots in `cache.flat` (n, K, held until the next call), tails[i, k] = the distance from goal k
    along the rest of the chain (n, K), and each chain's length (n,)."""
    n, k = chain_cells.shape[:2]
    cols = cache.free.shape[1]
    goals = (chain_cells[..., 0] * cols + chain_cells[..., 1]).astype(np.int64)
    slots = cache.slots_for(goals)
    flat = cache.flat
    legs = np.zeros((n, k), dtype=np.int64)  # legs[i, j] = dist(goal j, goal j + 1)
    for j in range(k - 1):
        legs[:, j] = flat[slots[:, j + 1], goals[:, j]]
    tails = np.ascontiguousarray(np.cumsum(legs[:, ::-1], axis=1)[:, ::-1])
    return goals, slots, tails, np.full(n, k, dtype=np.int64)
