"""The compiled window search of `windowed`: a PIBT rollout for the first plan, then LNS over the window.

- `pibt_rollout` plays `policies.pibt.pibt_step` forward over the window from step `t_from` (0 for a fresh plan;
  T - 1 to extend the previous plan, shifted by one step, by its missing last step). Priorities are PIBT's
  (steps since the last arrival plus a tie-break), an arrival in the window restarting an agent's from 0, and
  each agent heads for the goal of the chain it is on (its last one, once the chain is done); PIBT reads the
  distances through its `keys`, so no per-agent map-sized table is ever built.
- `lns_iterations` then frees a neighbourhood of agents again and again, replans them one by one with
  `kernels.window_astar` against everyone else's window paths, and keeps the new paths only when their summed
  window cost is lower (the plan stays conflict-free after every iteration). Neighbourhoods, half each at
  random: *local*, an agent drawn by its delay (its window cost above its bound from the start) and the agents
  that hold, at any step of the window, the cells nearest its start (breadth-first); *random*, agents drawn
  uniformly.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from envs.random import random_below, random_unit, shuffle
from envs.rules import MOVES
from policies.pibt import pibt_step
from policies.windowed.kernels import (
    NO_PATH,
    NOBODY,
    advance_goals,
    bound_rest,
    distance_to_go,
    path_cost,
    set_path,
    window_astar,
)


@njit(cache=True)
def pibt_rollout(
    free, moves, num_moves, tables, slots, goals, tails, count, lifelong, paths, t_from, prio0, rng, scratch, keys
):
    """Fill paths[:, t_from + 1:] by PIBT steps from paths[:, t_from] (steps 0 .. t_from are kept).

    prio0 (n,): the agents' PIBT priorities at step 0; keys (n, 5) float64 scratch for what PIBT sorts on (each
    agent's table distance after each legal action: no (n, rows, cols) tables); scratch a
    `policies.pibt.PIBTScratch`.
    """
    cols = free.shape[1]
    n, span = paths.shape
    k = np.zeros(n, dtype=np.int64)
    prio = np.empty(n, dtype=np.float64)
    positions = np.empty((n, 2), dtype=np.int64)
    active = np.ones(n, dtype=np.bool_)
    fixed = np.zeros(n, dtype=np.bool_)
    actions = np.zeros(n, dtype=np.int64)
    no_tables = np.zeros((1, 1, 1), dtype=np.int64)  # pibt_step's dist, never read when keys are given
    for i in range(n):
        prio[i] = prio0[i] + t_from
        tie = prio0[i] - np.floor(prio0[i])
        kk = advance_goals(paths[i, 0], 0, goals[i], count[i], lifelong)
        for t in range(1, t_from + 1):
            k2 = advance_goals(paths[i, t], kk, goals[i], count[i], lifelong)
            if k2 != kk:
                prio[i] = (t_from - t) + tie
            kk = k2
        k[i] = kk
    for t in range(t_from, span - 1):
        for i in range(n):
            table = tables[slots[i, min(k[i], count[i] - 1)]]
            r, c = paths[i, t] // cols, paths[i, t] % cols
            positions[i, 0], positions[i, 1] = r, c
            for j in range(num_moves[r, c]):
                a = moves[r, c, j]
                keys[i, a] = float(table[(r + MOVES[a, 0]) * cols + c + MOVES[a, 1]])
        order = np.argsort(-prio, kind="mergesort")
        pibt_step(free, no_tables, moves, num_moves, positions, active, order, fixed, rng, scratch, actions, keys)
        for i in range(n):
            cell = (positions[i, 0] + MOVES[actions[i], 0]) * cols + positions[i, 1] + MOVES[actions[i], 1]
            paths[i, t + 1] = cell
            k2 = advance_goals(cell, k[i], goals[i], count[i], lifelong)
            if k2 != k[i]:
                prio[i] = prio[i] - np.floor(prio[i])
            else:
                prio[i] += 1.0
            k[i] = k2


@njit(cache=True)
def plan_costs(paths, tables, slots, goals, tails, count, lifelong, weight, costs, lower):
    """Each agent's window cost (costs) and its bound from the start (lower); returns the arrivals in the plan."""
    arrivals = 0
    horizon = paths.shape[1] - 1
    for i in range(paths.shape[0]):
        c, a = path_cost(paths[i], tables, slots[i], goals[i], tails[i], count[i], lifelong, weight)
        costs[i] = c
        arrivals += a
        k = advance_goals(paths[i, 0], 0, goals[i], count[i], lifelong)
        d = distance_to_go(tables, slots[i], tails[i], count[i], paths[i, 0], k)
        lower[i] = bound_rest(d, k, tails[i], count[i], weight, horizon)
    return arrivals


@njit(cache=True)
def _local_members(paths, occ, nbr, costs, lower, size, rng, members, mark, stamp, seen, queue):
    """An agent drawn by delay, then the agents on the cells nearest its start at any step; the count chosen."""
    n = paths.shape[0]
    total = 0
    for i in range(n):
        total += costs[i] - lower[i] + 1
    pick = random_below(rng, total)
    agent = 0
    while pick >= costs[agent] - lower[agent] + 1:
        pick -= costs[agent] - lower[agent] + 1
        agent += 1
    members[0] = agent
    mark[agent] = stamp
    count = 1
    head, tail = 0, 1
    queue[0] = paths[agent, 0]
    seen[paths[agent, 0]] = stamp
    while head < tail and count < size:
        cell = queue[head]
        head += 1
        for t in range(occ.shape[0]):
            j = occ[t, cell]
            if j != NOBODY and mark[j] != stamp and count < size:
                mark[j] = stamp
                members[count] = j
                count += 1
        for m in range(1, 5):
            nxt = nbr[cell, m]
            if nxt >= 0 and seen[nxt] != stamp:
                seen[nxt] = stamp
                queue[tail] = nxt
                tail += 1
    return count


@njit(cache=True)
def _random_members(n, size, rng, members, mark, stamp):
    """`size` distinct agents drawn uniformly (at most n)."""
    count = 0
    while count < min(size, n):
        j = random_below(rng, n)
        if mark[j] != stamp:
            mark[j] = stamp
            members[count] = j
            count += 1
    return count


@njit(cache=True)
def lns_iterations(
    iterations,
    size,
    paths,
    occ,
    nbr,
    tables,
    slots,
    goals,
    tails,
    count,
    lifelong,
    weight,
    costs,
    lower,
    rng,
    astar,
    work,
):
    """`iterations` LNS iterations on the window plan `paths` (n, T + 1) with its occupancy `occ` and per-agent
    window costs `costs`, all updated in place; returns the iterations accepted.

    work = (mark (n,), seen (cells,), queue (cells,), stamp (1,), members (size,), saved (size, T + 1),
    trial (size, T + 1), trial_costs (size,)) int64 scratch; astar a `kernels.make_astar_scratch`.
    """
    mark, seen, queue, stamp, members, saved, trial, trial_costs = work
    n = paths.shape[0]
    accepted = 0
    for _ in range(iterations):
        stamp[0] += 1
        if random_unit(rng) < 0.5:
            m = _local_members(paths, occ, nbr, costs, lower, size, rng, members, mark, stamp[0], seen, queue)
        else:
            m = _random_members(n, size, rng, members, mark, stamp[0])
        shuffle(members, m, rng)
        before = 0
        for q in range(m):
            j = members[q]
            before += costs[j]
            saved[q, :] = paths[j]
            set_path(occ, paths[j], NOBODY)
        after = 0
        placed = 0
        for q in range(m):
            j = members[q]
            c = window_astar(
                occ,
                nbr,
                tables,
                slots[j],
                goals[j],
                tails[j],
                count[j],
                lifelong,
                weight,
                paths[j, 0],
                astar,
                trial[q],
            )
            if c == NO_PATH:
                break
            set_path(occ, trial[q], j)
            trial_costs[q] = c
            after += c
            placed += 1
        if placed == m and after < before:
            accepted += 1
            for q in range(m):
                paths[members[q], :] = trial[q]
                costs[members[q]] = trial_costs[q]
            continue
        for q in range(placed):
            set_path(occ, trial[q], NOBODY)
        for q in range(m):
            set_path(occ, saved[q], members[q])
    return accepted


def make_lns_work(num_agents: int, cells: int, horizon: int, size: int) -> tuple[np.ndarray, ...]:
    """`lns_iterations`' scratch for n agents, a map of `cells`, windows of `horizon` steps, neighbourhoods of `size`."""
    return (
        np.zeros(num_agents, dtype=np.int64),
        np.zeros(cells, dtype=np.int64),
        np.zeros(cells, dtype=np.int64),
        np.zeros(1, dtype=np.int64),
        np.zeros(size, dtype=np.int64),
        np.zeros((size, horizon + 1), dtype=np.int64),
        np.zeros((size, horizon + 1), dtype=np.int64),
        np.zeros(size, dtype=np.int64),
    )
