"""Plain-Python twins of `policies.windowed.kernels` (the oracles of tests/test_windowed.py): slow and obviously
correct. The window search here is a dynamic programme over the window's steps (every state of every step), not
an A*, so it shares nothing with the compiled search but the rules."""

from __future__ import annotations

import numpy as np

NOBODY = -1


def reference_chain_index(cell: int, k: int, goals: list[int], lifelong: bool) -> int:
    """The chain index after standing on `cell` with index k (past every chain goal it stands on)."""
    while lifelong and k < len(goals) and goals[k] == cell:
        k += 1
    return k


def reference_to_go(tables: np.ndarray, slots: list[int], tails: list[int], cell: int, k: int, weight: int) -> int:
    """One step's cost: D, the distance to go along the chain (0 once the chain is done), plus `weight` for each
    chain goal not reached yet."""
    distance = 0 if k >= len(slots) else int(tables[slots[k], cell]) + int(tails[k])
    return distance + weight * (len(slots) - k)


def reference_path_cost(
    path: list[int],
    tables: np.ndarray,
    slots: list[int],
    goals: list[int],
    tails: list[int],
    lifelong: bool,
    weight: int = 0,
) -> tuple[int, int]:
    """(window cost, arrivals) of a path: the sum of D over steps 1 .. T, and the chain goals reached."""
    k = reference_chain_index(path[0], 0, goals, lifelong)
    arrivals, cost = k, 0
    for cell in path[1:]:
        k2 = reference_chain_index(cell, k, goals, lifelong)
        arrivals += k2 - k
        k = k2
        cost += reference_to_go(tables, slots, tails, cell, k, weight)
    return cost, arrivals


def reference_window_cost(
    occ: np.ndarray,
    free: np.ndarray,
    tables: np.ndarray,
    slots: list[int],
    goals: list[int],
    tails: list[int],
    lifelong: bool,
    start: int,
    weight: int = 0,
) -> int | None:
    """The least window cost from `start` avoiding occ (T + 1, cells) (no vertex, no swap), or None: step by
    step, the least cost of every (cell, chain index) reachable at that step."""
    rows, cols = free.shape
    horizon = occ.shape[0] - 1
    layer = {(start, reference_chain_index(start, 0, goals, lifelong)): 0}
    for t in range(horizon):
        nxt_layer: dict[tuple[int, int], int] = {}
        for (cell, k), cost in layer.items():
            r, c = divmod(cell, cols)
            for dr, dc in ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)):
                nr, nc = r + dr, c + dc
                if not (0 <= nr < rows and 0 <= nc < cols and free[nr, nc]):
                    continue
                nxt = nr * cols + nc
                if occ[t + 1, nxt] != NOBODY:
                    continue
                if nxt != cell and occ[t, nxt] != NOBODY and occ[t + 1, cell] == occ[t, nxt]:
                    continue
                nk = reference_chain_index(nxt, k, goals, lifelong)
                value = cost + reference_to_go(tables, slots, tails, nxt, nk, weight)
                if value < nxt_layer.get((nxt, nk), value + 1):
                    nxt_layer[(nxt, nk)] = value
        layer = nxt_layer
    return min(layer.values()) if layer else None
