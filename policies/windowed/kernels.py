"""The compiled core of `windowed`: the window objective and the single-agent space-time A* that minimises it.

A window plan gives every agent a path of T + 1 flat cells (`paths[i, t]`, t = 0 .. T, `row * cols + col`).
Each agent has a chain of `count[i]` goals (its current goal, then the future goals the planner was told);
`tables[slots[i, k]]` is the BFS distance (flat, capped at the number of cells) to its k-th goal and `tails[i, k]`
the distance along the rest of the chain from goal k to its last goal. At step t the agent's *distance to go* is

    D(t) = dist(paths[i, t], goal k) + tails[i, k]    (0 once the chain is done, k == count[i])

where k is the number of chain goals reached so far (lifelong MAPF: stepping onto goal k moves on to goal k + 1;
classic MAPF, `lifelong=False`: k stays 0, so an agent may leave its goal but pays for it). The window cost of a
path is the sum over t = 1 .. T of D(t) + weight * (count[i] - k), the second term (`arrival_weight`, lifelong
MAPF only) charging `weight` per step for each chain goal not yet reached: weight * the arrival times, so a
plan that lets one agent arrive at the cost of the others' detours wins once the weight outgrows the detours
(with weight 0 a jam where nobody arrives can cost no more than untying it). It rewards arrivals (D drops to
the next goal's chain, or to 0), and earlier arrivals and progress more than later ones; so the tie-break
toward progress is explicit.

`window_astar` finds, for one agent, the path of least window cost that avoids the other agents' paths (`occ`:
the agent holding each cell at each step; vertex and swap conflicts are forbidden, following and rotations are
allowed, as under POGEMA's soft collisions). `policies.windowed.reference` holds the plain-Python twins.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from policies.astar import heap_pop, heap_push

NOBODY = -1  # no agent in a cell at a step
NO_PATH = -1  # the search found no conflict-free path over the window


@njit(cache=True, inline="always")
def advance_goals(cell, k, goals_i, count_i, lifelong):
    """The chain index after standing on `cell` with index k: past every goal of the chain it stands on."""
    if lifelong:
        while k < count_i and goals_i[k] == cell:
            k += 1
    return k


@njit(cache=True, inline="always")
def distance_to_go(tables, slots_i, tails_i, count_i, cell, k):
    """D: the distance to go along the chain from `cell` with chain index k (0 when the chain is done)."""
    if k >= count_i:
        return 0
    return np.int64(tables[slots_i[k], cell]) + tails_i[k]


@njit(cache=True, inline="always")
def to_go(tables, slots_i, tails_i, count_i, cell, k, weight):
    """One step's cost: D plus `weight` for each chain goal not yet reached."""
    return distance_to_go(tables, slots_i, tails_i, count_i, cell, k) + weight * (count_i - k)


@njit(cache=True, inline="always")
def bound_to_end(d, remaining):
    """A lower bound of the window cost still to pay from D = d with `remaining` steps left: D can drop by at
    most one a step, so the least is sum_{s=1..remaining} max(d - s, 0)."""
    m = min(remaining, d)
    return m * d - m * (m + 1) // 2


@njit(cache=True, inline="always")
def bound_rest(d, k, tails_i, count_i, weight, remaining):
    """A lower bound (consistent: the cost of the unobstructed shortest chain path) of the window cost still to
    pay from distance to go d at chain index k with `remaining` steps left: D drops by at most one a step, and
    chain goal j >= k cannot be reached before step d - tails_i[j], so it is charged for the steps before."""
    b = bound_to_end(d, remaining)
    if weight > 0:
        for j in range(k, count_i):
            b += weight * min(max(d - tails_i[j] - 1, 0), remaining)
    return b


@njit(cache=True)
def path_cost(path, tables, slots_i, goals_i, tails_i, count_i, lifelong, weight):
    """(window cost, arrivals) of one agent's path (T + 1 cells, step 0 its start)."""
    k = advance_goals(path[0], 0, goals_i, count_i, lifelong)
    arrivals = k
    cost = 0
    for t in range(1, path.shape[0]):
        k2 = advance_goals(path[t], k, goals_i, count_i, lifelong)
        arrivals += k2 - k
        k = k2
        cost += to_go(tables, slots_i, tails_i, count_i, path[t], k, weight)
    return cost, arrivals


@njit(cache=True)
def fill_occupancy(paths, occ):
    """occ[t, cell] = the agent on `cell` at step t (NOBODY elsewhere), from paths (n, T + 1)."""
    occ[:, :] = NOBODY
    for i in range(paths.shape[0]):
        for t in range(paths.shape[1]):
            occ[t, paths[i, t]] = i


@njit(cache=True)
def set_path(occ, path, value):
    """Write `value` (an agent, or NOBODY to clear) in occ along `path`."""
    for t in range(path.shape[0]):
        occ[t, path[t]] = value


@njit(cache=True)
def window_astar(occ, nbr, tables, slots_i, goals_i, tails_i, count_i, lifelong, weight, start, scratch, out):
    """The least window cost of one agent from `start` (step 0) over T = occ.shape[0] - 1 steps, avoiding the
    agents in occ (the agent itself must not be in it); writes its path to out (T + 1,). Returns NO_PATH when
    every path collides.

    States are (step, cell, chain index), flat `(t * (K + 1) + k) * cells + cell` with K = goals_i.shape[0];
    scratch = (g, seen, closed, parent, heap, stamp): arrays of at least that many states (heap twice that, plus
    one), `seen`/`closed` entries equal to stamp[0] count as set, so nothing is cleared between searches. The
    open list orders on (g + bound, later step first, state index): deterministic, and the bound is consistent,
    so the first state of the last step taken off it is optimal.
    """
    g, seen, closed, parent, heap, stamp = scratch
    stamp[0] += 1
    mark = stamp[0]
    horizon = occ.shape[0] - 1
    cells = nbr.shape[0]
    width = goals_i.shape[0] + 1
    states = (horizon + 1) * width * cells
    k0 = advance_goals(start, 0, goals_i, count_i, lifelong)
    s0 = k0 * cells + start
    g[s0] = 0
    seen[s0] = mark
    parent[s0] = -1
    d0 = distance_to_go(tables, slots_i, tails_i, count_i, start, k0)
    f0 = bound_rest(d0, k0, tails_i, count_i, weight, horizon)
    size = heap_push(heap, 0, (f0 * (horizon + 1) + horizon) * states + s0)
    while size > 0:
        key, size = heap_pop(heap, size)
        s = key % states
        if closed[s] == mark:
            continue
        closed[s] = mark
        cell = s % cells
        k = (s // cells) % width
        t = s // (cells * width)
        if t == horizon:
            here = s
            for step in range(horizon, -1, -1):
                out[step] = here % cells
                here = parent[here]
            return g[s]
        nt = t + 1
        for m in range(5):
            nxt = nbr[cell, m]
            if nxt < 0 or occ[nt, nxt] != NOBODY:
                continue
            if nxt != cell:
                other = occ[t, nxt]
                if other != NOBODY and occ[nt, cell] == other:
                    continue  # a swap with the agent coming the other way
            nk = advance_goals(nxt, k, goals_i, count_i, lifelong)
            ns = (nt * width + nk) * cells + nxt
            if closed[ns] == mark:
                continue
            d = distance_to_go(tables, slots_i, tails_i, count_i, nxt, nk)
            ng = g[s] + d + weight * (count_i - nk)
            if seen[ns] == mark and g[ns] <= ng:
                continue
            seen[ns] = mark
            g[ns] = ng
            parent[ns] = s
            f = ng + bound_rest(d, nk, tails_i, count_i, weight, horizon - nt)
            size = heap_push(heap, size, (f * (horizon + 1) + horizon - nt) * states + ns)
    return NO_PATH


def make_astar_scratch(horizon: int, cells: int, chain: int) -> tuple[np.ndarray, ...]:
    """`window_astar`'s scratch for windows of `horizon` steps and goal chains of up to `chain` goals."""
    states = (horizon + 1) * (chain + 1) * cells
    return (
        np.zeros(states, dtype=np.int64),
        np.zeros(states, dtype=np.int64),
        np.zeros(states, dtype=np.int64),
        np.zeros(states, dtype=np.int64),
        np.zeros(5 * states + 1, dtype=np.int64),
        np.zeros(1, dtype=np.int64),
    )
