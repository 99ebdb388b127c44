"""Large neighbourhood search that shortens a conflict-free joint plan (MAPF-LNS, Li et al., IJCAI 2021).

LaCAM finds a plan quickly but its sum of costs is far from the least (docs/benchmark.md: +10% to +60% above
the benchmark's refined LaCAM). LNS takes such a plan and, again and again, frees a few agents (a
*neighbourhood*), replans each of them in turn with a space-time A* that avoids every other agent's path,
and keeps the new paths only when their sum of costs is lower. The plan stays conflict-free after every
step, so the search can stop at any time (iterations or seconds) with a plan at least as good as the one it
got. This is the refinement the benchmark's recorded LaCAM (lacam3 with its LNS refiner threads) runs; we
learned it from the paper and wrote our own compiled version.

- Cost (the plan's sum of costs, POGEMA's SoC): per agent, the step since which it stands on its goal to the
  end (`on_target="nothing"`), or the step it steps onto its goal and leaves (`finish`).
- Conflicts avoided: two agents in one cell, two agents swapping cells; an agent resting on its goal blocks
  its cell for good. With `no_follow` (the sequential collision rules) a replanned agent also never moves
  into a cell that another agent stands on at that moment, nor leaves a cell that another enters in the
  same step, so it adds no following and no rotations, which those rules could not execute.
- Neighbourhoods (adaptive choice as in MAPF-LNS, weights moved by the improvements each one brings):
  *agent-based*, a delayed agent (drawn by its delay, steps beyond its shortest path) with the agents whose
  paths cross a shortest path of its own; *intersection*, the agents whose paths pass nearest to a random
  cell with three or more ways; *random*, agents drawn uniformly.
- Deterministic: one `envs.random` generator draws every choice; an iteration limit and a work limit (states
  expanded by the single-agent searches) give the same plan on every machine, a time budget stops earlier
  where the machine is slower or busier.

`policies.lns_reference` holds the plain-Python twin of the single-agent search (the oracle of its tests).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from envs.grid_tables import UNREACHABLE, goal_distances
from envs.random import new_rng, random_below, random_unit, shuffle
from envs.rules import MOVES
from policies.astar import heap_pop, heap_push
from policies.base import PolicyError, check_seed, checked_map_and_goals

GONE = -1  # an agent off the grid (finished), as in policies.lacam
NOBODY = -1  # no agent in a cell
NO_PATH = -1  # the single-agent search found no path within the horizon
AGENT_BASED, INTERSECTION, RANDOM = 0, 1, 2
NUM_STRATEGIES = 3
REACTION = 0.1  # how fast a neighbourhood's weight follows the improvements it brings
CHUNK = 16  # iterations per compiled call between two looks at the clock
# counts: iterations, accepted, failed replans, cost now, A* states expanded
ITERATIONS, ACCEPTED, FAILED, COST, EXPANSIONS = 0, 1, 2, 3, 4


# --- tables ----------------------------------------------------------------------------------------


def neighbour_table(free: np.ndarray) -> np.ndarray:
    """(cells, 5) int32: per flat cell, itself (wait) then the free neighbours in action order, -1 for none."""
    rows, cols = free.shape
    table = np.full((rows * cols, 5), -1, dtype=np.int32)
    r, c = np.divmod(np.arange(rows * cols), cols)
    table[:, 0] = np.where(free.reshape(-1), np.arange(rows * cols), -1)
    for a in range(1, 5):
        nr, nc = r + MOVES[a, 0], c + MOVES[a, 1]
        inside = (nr >= 0) & (nr < rows) & (nc >= 0) & (nc < cols)
        ok = inside & free.reshape(-1)
        ok[ok] &= free[nr[ok], nc[ok]]
        table[:, a] = np.where(ok, nr * cols + nc, -1)
    return table


@njit(cache=True)
def occupied_cell(cells, goals, t, i, finish):
    """The cell agent i holds at step t: its plan cell, under `finish` its goal at the step it arrives, else NOBODY."""
    cell = cells[t, i]
    if cell != GONE:
        return cell
    if finish and t > 0 and cells[t - 1, i] != GONE:
        return goals[i]
    return NOBODY


@njit(cache=True)
def _mark(occ, cells, goals, i, finish, value):
    for t in range(cells.shape[0]):
        cell = occupied_cell(cells, goals, t, i, finish)
        if cell != NOBODY:
            occ[t, cell] = value


@njit(cache=True)
def agent_cost(cells, goals, i, finish):
    """Agent i's cost in the plan: the step since which it rests on its goal (finish: the step it leaves)."""
    last = cells.shape[0] - 1
    if finish:
        for t in range(1, last + 1):
            if cells[t, i] == GONE and cells[t - 1, i] != GONE:
                return t
        return 0 if cells[0, i] == GONE else last
    t = last
    while t > 0 and cells[t - 1, i] == goals[i]:
        t -= 1
    return t if cells[last, i] == goals[i] else last


# --- the single-agent space-time A* -------------------------------------------------------------


@njit(cache=True)
def space_time_astar(occ, nbr, h, start, goal, finish, no_follow, seen, stamp, parent, heap, out, work):
    """Earliest arrival of one agent from `start` (at step 0) to `goal`, avoiding the agents in `occ`.

    occ (T + 1, cells) int32: the agent holding each cell at each step (NOBODY free; the agent itself must not
    be in it). h (cells,): BFS distances to the goal. Without `finish` the agent must then rest on its goal to
    step T, so it arrives only after the last step anyone else holds the goal. Returns the arrival step and
    writes the path to out (T + 1,) (the goal after arrival; GONE from the arrival on under `finish`), or NO_PATH. Scratch: seen
    and parent ((T + 1) * cells, int32; seen entries equal to `stamp` count as seen, so no reset is needed),
    heap ((T + 1) * cells, int64). Ties go to the later step (deeper first), then the lower key. Adds the
    states it expands to work[0] (int64): the machine-independent measure of LNS's work budget.
    """
    horizon = occ.shape[0] - 1
    cells = nbr.shape[0]
    last_busy = -1
    if not finish:
        for t in range(horizon, -1, -1):
            if occ[t, goal] != NOBODY:
                last_busy = t
                break
    if h[start] >= UNREACHABLE or max(h[start], last_busy + 1) > horizon:
        return NO_PATH
    span = horizon + 1
    earliest = last_busy + 1  # no arrival before the goal is free for good: a bound that sends ties deeper
    size = heap_push(heap, 0, (max(h[start], earliest) * span + horizon) * cells + start)
    seen[start] = stamp
    parent[start] = -1
    while size > 0:
        key, size = heap_pop(heap, size)
        work[0] += 1
        cell = key % cells
        t = horizon - (key // cells) % span
        if cell == goal and (finish or t > last_busy):
            k = t
            here = cell
            while k >= 0:
                out[k] = here
                here = parent[k * cells + here]
                k -= 1
            for k in range(t if finish else t + 1, horizon + 1):
                out[k] = GONE if finish else goal  # under finish GONE from the arrival on, as policies.lacam writes it
            return t
        if t == horizon or (finish and cell == goal):
            continue
        nt = t + 1
        for m in range(5):
            nxt = nbr[cell, m]
            if nxt < 0:
                continue
            index = nt * cells + nxt
            if seen[index] == stamp or occ[nt, nxt] != NOBODY:
                continue
            if nxt != cell:
                other = occ[t, nxt]
                if other != NOBODY and (no_follow or occ[nt, cell] == other):
                    continue  # a swap, or (no_follow) following someone out of nxt
                if no_follow and occ[nt, cell] != NOBODY:
                    continue  # (no_follow) someone following this agent into the cell it leaves
            f = max(nt + h[nxt], earliest)
            if f > horizon:
                continue
            seen[index] = stamp
            parent[index] = cell
            size = heap_push(heap, size, (f * span + horizon - nt) * cells + nxt)
    return NO_PATH


# --- the neighbourhood search -------------------------------------------------------------------


@njit(cache=True)
def _add_visitors(occ, cell, movable, mark, members, count, limit):
    """Append to members[count:] the movable, unmarked agents that hold `cell` at any step (marking them), until
    `limit` members; the new count."""
    for t in range(occ.shape[0]):
        if count >= limit:
            break
        j = occ[t, cell]
        if j != NOBODY and not mark[j] and movable[j]:
            mark[j] = True
            members[count] = j
            count += 1
    return count


@njit(cache=True)
def _agent_based(cells, occ, nbr, dist, costs, movable, size, rng, members, mark):
    """A delayed agent (drawn by its delay) and the agents whose paths cross its shortest path; 0 if none is delayed."""
    n = cells.shape[1]
    total = 0.0
    for i in range(n):
        if movable[i]:
            total += max(0, costs[i] - dist[i, cells[0, i]])
    if total == 0.0:
        return 0
    pick = random_unit(rng) * total
    a = -1
    for i in range(n):
        if movable[i]:
            delay = max(0, costs[i] - dist[i, cells[0, i]])
            if delay > 0:
                a = i
                pick -= delay
                if pick < 0:
                    break
    count = 0
    mark[a] = True
    cell = cells[0, a]
    while True:
        count = _add_visitors(occ, cell, movable, mark, members, count, members.shape[0] - 1)
        d = dist[a, cell]
        if d == 0:
            break
        for m in range(1, 5):
            nxt = nbr[cell, m]
            if nxt >= 0 and dist[a, nxt] == d - 1:
                cell = nxt
                break
    for k in range(count):
        mark[members[k]] = False
    mark[a] = False
    shuffle(members, count, rng)
    count = min(count, size - 1)
    members[count] = a
    return count + 1


@njit(cache=True)
def _intersection(occ, nbr, movable, size, rng, members, mark, queue, reached):
    """The first `size` agents met by a BFS out of a random intersection (a cell with three or more ways), at any step."""
    cells = nbr.shape[0]
    start = -1
    for _ in range(64):
        cell = np.int64(random_below(rng, cells))
        ways = 0
        for m in range(1, 5):
            ways += nbr[cell, m] >= 0
        if nbr[cell, 0] >= 0 and ways >= 3:
            start = cell
            break
    if start < 0:
        return 0
    count = 0
    head, tail = 0, 1
    queue[0] = start
    reached[start] = True
    while head < tail and count < size:
        cell = queue[head]
        head += 1
        count = _add_visitors(occ, cell, movable, mark, members, count, size)
        for m in range(1, 5):
            nxt = nbr[cell, m]
            if nxt >= 0 and not reached[nxt]:
                reached[nxt] = True
                queue[tail] = nxt
                tail += 1
    for k in range(tail):
        reached[queue[k]] = False
    for k in range(count):
        mark[members[k]] = False
    return count


@njit(cache=True)
def _random_members(movable, size, rng, members, pool):
    count = 0
    for i in range(movable.shape[0]):
        if movable[i]:
            pool[count] = i
            count += 1
    shuffle(pool, count, rng)
    count = min(count, size)
    members[:count] = pool[:count]
    return count


@njit(cache=True)
def _choose(weights, rng):
    pick = random_unit(rng) * weights.sum()
    for s in range(weights.shape[0] - 1):
        pick -= weights[s]
        if pick < 0:
            return s
    return weights.shape[0] - 1


@njit(cache=True)
def lns_iterations(
    cells,
    goals,
    dist,
    nbr,
    occ,
    costs,
    movable,
    finish,
    no_follow,
    size,
    rng,
    weights,
    counts,
    scratch,
    iterations,
    work_limit,
):
    """Run `iterations` LNS iterations on `cells` ((T + 1, n) flat cells, changed in place), `occ` matching it;
    none begins once counts[EXPANSIONS] has reached `work_limit` (< 0: no limit).

    scratch: (seen, parent, heap, members, pool, mark, old, new, stamp, queue, reached) as `make_scratch` builds them.
    """
    seen, parent, heap, members, pool, mark, old, new, stamp, queue, reached = scratch
    horizon = cells.shape[0] - 1
    work = counts[EXPANSIONS:]
    for _ in range(iterations):
        if 0 <= work_limit <= work[0]:
            return
        strategy = _choose(weights, rng)
        count = 0
        if strategy == AGENT_BASED:
            count = _agent_based(cells, occ, nbr, dist, costs, movable, size, rng, members, mark)
        elif strategy == INTERSECTION:
            count = _intersection(occ, nbr, movable, size, rng, members, mark, queue, reached)
        if count == 0:
            strategy = RANDOM
            count = _random_members(movable, size, rng, members, pool)
        counts[ITERATIONS] += 1
        if count == 0:
            return
        shuffle(members, count, rng)
        before = 0
        for k in range(count):
            i = members[k]
            before += costs[i]
            old[k, :] = cells[:, i]
            _mark(occ, cells, goals, i, finish, NOBODY)
        after = 0
        planned = 0
        for k in range(count):
            i = members[k]
            stamp[0] += 1
            arrival = space_time_astar(
                occ, nbr, dist[i], old[k, 0], goals[i], finish, no_follow, seen, stamp[0], parent, heap, new[k], work
            )
            if arrival == NO_PATH:
                break
            planned += 1
            after += arrival
            for t in range(horizon + 1):
                cells[t, i] = new[k, t]
            _mark(occ, cells, goals, i, finish, i)
        if planned == count and after <= before:
            counts[ACCEPTED] += 1
            counts[COST] -= before - after
            for k in range(count):
                costs[members[k]] = agent_cost(cells, goals, members[k], finish)
            gain = before - after
        else:
            if planned < count:
                counts[FAILED] += 1
            for k in range(planned):
                _mark(occ, cells, goals, members[k], finish, NOBODY)
            for k in range(count):
                i = members[k]
                for t in range(horizon + 1):
                    cells[t, i] = old[k, t]
                _mark(occ, cells, goals, i, finish, i)
            gain = 0
        weights[strategy] = (1.0 - REACTION) * weights[strategy] + REACTION * gain
        weights[strategy] = max(weights[strategy], 1e-3)


def make_scratch(horizon: int, cells: int, num_agents: int, size: int) -> tuple[np.ndarray, ...]:
    """The work arrays of `lns_iterations` for a plan of `horizon` steps on `cells` cells."""
    states = (horizon + 1) * cells
    return (
        np.zeros(states, dtype=np.int32),
        np.zeros(states, dtype=np.int32),
        np.zeros(states, dtype=np.int64),
        np.zeros(max(num_agents, 1) + 1, dtype=np.int64),
        np.zeros(max(num_agents, 1), dtype=np.int64),
        np.zeros(max(num_agents, 1), dtype=np.bool_),
        np.zeros((size, horizon + 1), dtype=np.int64),
        np.zeros((size, horizon + 1), dtype=np.int64),
        np.zeros(1, dtype=np.int32),
        np.zeros(cells, dtype=np.int64),
        np.zeros(cells, dtype=np.bool_),
    )


# --- the entry point ------------------------------------------------------------------------------


@dataclass(frozen=True)
class LNSResult:
    """A refined plan and how the refinement went. `cells` (T + 1, n) int64 flat cells, GONE off the grid."""

    cells: np.ndarray
    cost_before: int  # sum of costs of the plan given
    cost: int  # sum of costs of the refined plan (never above cost_before)
    iterations: int
    accepted: int  # iterations whose new paths were kept
    failed: int  # iterations where an agent found no path within the horizon
    seconds: float
    expansions: int  # states the single-agent searches expanded (what `work_limit` bounds)


def plan_cost(cells: np.ndarray, goals_flat: np.ndarray, finish: bool) -> int:
    """Sum of costs of a plan ((T + 1, n) flat cells): `agent_cost` summed over the agents."""
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    return int(sum(agent_cost(cells, goals_flat, i, finish) for i in range(cells.shape[1])))


def checked_plan(free: np.ndarray, cells: object, num_agents: int) -> np.ndarray:
    """`cells` as a (T + 1, n) int64 plan on `free`, or a one-line `PolicyError`: flat free cells or GONE, an
    agent gone for good once gone, moves to a neighbour or waits, never two agents in one cell."""
    plan = np.asarray(cells)
    n = num_agents
    if plan.ndim != 2 or plan.shape[1] != n or plan.shape[0] < 1 or plan.dtype.kind not in "iu":
        raise PolicyError(f"a plan of {n} agents must be (T + 1, {n}) integer cells, got {plan.dtype} {plan.shape}")
    plan = plan.astype(np.int64)
    rows, cols = free.shape
    gone = plan == GONE
    if ((plan < GONE) | (plan >= rows * cols)).any():
        raise PolicyError(f"plan cells must be GONE ({GONE}) or flat cells of the {rows}x{cols} map")
    if not free.reshape(-1)[np.where(gone, 0, plan)][~gone].all():
        raise PolicyError("the plan puts an agent on a blocked cell")
    if (gone[:-1] & ~gone[1:]).any():
        raise PolicyError("the plan brings back an agent that had left the grid")
    both = ~gone[:-1] & ~gone[1:]
    step = np.abs(plan[1:] // cols - plan[:-1] // cols) + np.abs(plan[1:] % cols - plan[:-1] % cols)
    if (step[both] > 1).any():
        raise PolicyError("the plan moves an agent to a cell that is not a neighbour")
    for t in range(plan.shape[0]):
        row = plan[t][~gone[t]]
        if len(np.unique(row)) < len(row):
            raise PolicyError(f"the plan puts two agents in one cell at step {t}")
    return plan


def check_refine_budget(iterations: object, time_budget: object, size: object, work_limit: object = None) -> None:
    """One-line `PolicyError`s for an iteration limit, a time budget, a work limit or a neighbourhood size out of
    range."""
    if isinstance(iterations, (bool, np.bool_)) or not isinstance(iterations, (int, np.integer)) or iterations < 0:
        raise PolicyError(f"iterations must be an integer >= 0, got {iterations!r}")
    if work_limit is not None and (
        isinstance(work_limit, (bool, np.bool_)) or not isinstance(work_limit, (int, np.integer)) or work_limit < 1
    ):
        raise PolicyError(f"the LNS work limit (A* expansions) must be an integer >= 1 or None, got {work_limit!r}")
    if time_budget is not None and (
        isinstance(time_budget, bool) or not isinstance(time_budget, (int, float)) or not time_budget > 0
    ):
        raise PolicyError(f"time_budget must be a number of seconds > 0 or None, got {time_budget!r}")
    if isinstance(size, (bool, np.bool_)) or not isinstance(size, (int, np.integer)) or not 1 <= size <= 1024:
        raise PolicyError(f"neighbourhood size must be an integer in 1..1024, got {size!r}")


def refine_plan(
    free: np.ndarray,
    goals: np.ndarray,
    cells: np.ndarray,
    *,
    finish: bool = False,
    no_follow: bool = False,
    horizon: int | None = None,
    rng: np.ndarray | int = 0,
    iterations: int = 1000,
    time_budget: float | None = None,
    work_limit: int | None = None,
    size: int = 8,
    dist: np.ndarray | None = None,
) -> LNSResult:
    """Shorten the conflict-free plan `cells` ((T + 1, n) flat cells of map `free`, GONE off the grid, every
    agent on its goal, or gone, at the end) with LNS; at most `iterations` iterations and `time_budget` seconds,
    and no iteration begins after `work_limit` states expanded by the single-agent searches (a bound on the
    work that, unlike seconds, gives the same plan on every machine and under any load).

    `horizon`: the last step a new path may use (default and minimum: the plan's length T); the result is cut
    back to its makespan. `goals` (n, 2); `finish` and `no_follow` as in the module docstring; `rng` a seed
    or an `envs.random` generator (advanced in place); `size` agents per neighbourhood; `dist` is
    `goal_distances(free, goals)` when the caller has it.
    """
    began = time.perf_counter()
    check_refine_budget(iterations, time_budget, size, work_limit)
    free, goals = checked_map_and_goals(free, goals)
    plan = checked_plan(free, cells, len(goals))
    n = len(goals)
    rows, cols = free.shape
    length = plan.shape[0] - 1
    steps = length if horizon is None else max(int(horizon), length)
    goal_cells = goals[:, 0] * cols + goals[:, 1]
    done = (plan[-1] == GONE) if finish else (plan[-1] == goal_cells)
    if not done.all():
        raise PolicyError(f"only a solved plan can be refined: agent {int(np.flatnonzero(~done)[0])} ends off its goal")
    work = np.empty((steps + 1, n), dtype=np.int64)
    work[: length + 1] = plan
    work[length + 1 :] = plan[-1]
    generator = new_rng(check_seed(rng)) if isinstance(rng, (int, np.integer)) else rng
    if dist is None:
        dist = goal_distances(free, goals)
    flat_dist = np.ascontiguousarray(dist.reshape(n, rows * cols))
    nbr = neighbour_table(free)
    occ = np.full((steps + 1, rows * cols), NOBODY, dtype=np.int32)
    for i in range(n):
        _mark(occ, work, goal_cells, i, finish, i)
    costs = np.array([agent_cost(work, goal_cells, i, finish) for i in range(n)], dtype=np.int64)
    movable = work[0] != GONE
    size = int(min(size, max(int(movable.sum()), 1)))
    weights = np.ones(NUM_STRATEGIES, dtype=np.float64)
    counts = np.zeros(5, dtype=np.int64)
    counts[COST] = costs.sum()
    before = int(counts[COST])
    scratch = make_scratch(steps, rows * cols, n, size)
    args = (
        work,
        goal_cells,
        flat_dist,
        nbr,
        occ,
        costs,
        movable,
        bool(finish),
        bool(no_follow),
        size,
        generator,
        weights,
        counts,
        scratch,
    )
    limit = -1 if work_limit is None else int(work_limit)
    lns_iterations(*args, 0, limit)  # compiles (or loads) it before the clock runs
    clock = time.perf_counter()
    while counts[ITERATIONS] < iterations and movable.any() and not 0 <= limit <= counts[EXPANSIONS]:
        if time_budget is not None and time.perf_counter() - clock > time_budget:
            break
        lns_iterations(*args, int(min(CHUNK, iterations - counts[ITERATIONS])), limit)
    makespan = int(costs.max()) if n else 0
    return LNSResult(
        cells=work[: makespan + 1].copy(),
        cost_before=before,
        cost=int(counts[COST]),
        iterations=int(counts[ITERATIONS]),
        accepted=int(counts[ACCEPTED]),
        failed=int(counts[FAILED]),
        seconds=time.perf_counter() - began,
        expansions=int(counts[EXPANSIONS]),
    )
