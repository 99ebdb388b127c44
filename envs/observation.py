"""POGEMA's default local observation, computed by compiled code for all agents at once."""

from __future__ import annotations

import numpy as np
from numba import njit

OBSTACLES, AGENTS, TARGET = 0, 1, 2  # channel indices


@njit(cache=True)
def occupancy(positions, active, rows, cols, radius):
    """(rows + 2r, cols + 2r) bool: True where an active agent stands, in the frame padded by `radius`."""
    out = np.zeros((rows + 2 * radius, cols + 2 * radius), dtype=np.bool_)
    for j in range(positions.shape[0]):
        if active[j]:
            out[positions[j, 0] + radius, positions[j, 1] + radius] = True
    return out


@njit(cache=True)
def local_observations(free, goals, positions, active, radius, out):
    """Fill `out` (n, 3, 2r+1, 2r+1) float32 with each agent's view centred on its cell.

    Channel 0: 1 where blocked or off the grid. Channel 1: 1 where an active agent stands (itself
    included while active). Channel 2: 1 at the goal, or where the goal's direction leaves the window
    (the relative offset clipped to the radius, as POGEMA does). Linear in the agents (an occupancy grid,
    not a pass over every other agent).
    """
    n = positions.shape[0]
    rows, cols = free.shape
    size = 2 * radius + 1
    occupied = occupancy(positions, active, rows, cols, radius)
    out[:] = 0.0
    for i in range(n):
        r0 = positions[i, 0] - radius
        c0 = positions[i, 1] - radius
        for dr in range(size):
            r = r0 + dr
            for dc in range(size):
                c = c0 + dc
                if r < 0 or r >= rows or c < 0 or c >= cols or not free[r, c]:
                    out[i, 0, dr, dc] = 1.0
                if occupied[positions[i, 0] + dr, positions[i, 1] + dc]:
                    out[i, 1, dr, dc] = 1.0
        gr = min(max(goals[i, 0] - positions[i, 0], -radius), radius)
        gc = min(max(goals[i, 1] - positions[i, 1], -radius), radius)
        out[i, 2, radius + gr, radius + gc] = 1.0
    return out
