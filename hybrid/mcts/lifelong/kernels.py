"""The compiled parts of `lifelong_mamcts`: PIBT rollouts that score goals reached, and the tree over k agents.

One decision searches one joint step. The tree has one level per *tree agent* (the k agents that matter most
now, `hybrid.mcts.lifelong.agent.pick_tree_agents`): at a node of level d agent `tree[d]` picks one of its
moves, never one that an agent above it already claimed (vertex) or that swaps with one; below the last
decided level every other agent is planned by PIBT around the decided ones (`policies.pibt.pibt_step`'s
`fixed`), and the joint action is played out by `rollout_value`: `horizon` steps of PIBT with the priorities
`policies.pibt.ElapsedPriorities` gives, scoring each arrival (discounted) plus `progress` per cell an agent
comes nearer its goal. The tree's statistics are on edges (visits and return sums per (node, action)); a
node is made for an edge on its first visit, so each iteration adds at most one node (MAMCTS's expansion).

Simulated arrivals follow the rules being planned for: classic MAPF's "finish" takes the agent off the grid,
"nothing" leaves it on its goal (leaving it again costs the arrival back); in lifelong MAPF ("restart") the
agent takes its next known goal while it has one (`future`: the env's future goals, given only with the
agent's `future_goals` option), then one drawn by the rollout's own generator uniformly over its component
(`resample`; never the env's generators) or, without `resample`, stays parked and scores no more. The BFS
tables of drawn goals come from a cache per map (`GoalTables`); the rows of the shared distance array a
rollout changed are put back before it returns.

`reference.py` holds the plain-Python twins the tests compare these with.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from envs.core import make_workspace, step_agents
from envs.grid_tables import UNREACHABLE, bfs_into
from envs.random import random_below, random_u64
from envs.rules import FINISH, MOVES, NOTHING, RESTART
from policies.pibt import DISTANCE_ORDER, make_pibt_scratch, pibt_step

NO_SLOT = -1  # GoalTables.slot of a cell whose table is not cached
UNEXPANDED = -1  # Edges.child of an edge with no node yet


class GoalTables(NamedTuple):
    """A per-map cache of BFS tables by goal cell (the tables a rollout's drawn goals need), and the map's
    components (where the next goals are drawn from)."""

    slot: np.ndarray  # (rows * cols,) int64, the cache slot of each cell's table, or NO_SLOT
    tables: np.ndarray  # (S, rows, cols) int64, cached tables
    used: np.ndarray  # (1,) int64, slots in use
    queue: np.ndarray  # (rows * cols,) int64, BFS scratch
    comp_cells: np.ndarray  # (m, 2) int64, free cells grouped by component (row-major in each)
    comp_offsets: np.ndarray  # (components + 1,) int64
    comp_of: np.ndarray  # (rows * cols,) int64, each cell's component, -1 for blocked


class RolloutScratch(NamedTuple):
    """The arrays one rollout works in (reused; nothing here survives a call)."""

    positions: np.ndarray  # (n, 2) int64
    prev: np.ndarray  # (n, 2) int64, positions before the step
    goals: np.ndarray  # (n, 2) int64
    active: np.ndarray  # (n,) bool
    done: np.ndarray  # (n,) bool, scored its last arrival (parked, or off the grid)
    last: np.ndarray  # (n,) int64, step of the last goal reached (ElapsedPriorities.last_on_goal)
    actions: np.ndarray  # (n,) int64
    arrived: np.ndarray  # (n,) bool, step_agents' output
    touched: np.ndarray  # (n,) bool, the agent's row of `dist` holds a drawn goal's table
    key: np.ndarray  # (n,) float64, minus the priority (sort key)
    known: np.ndarray  # (n,) int64, how many of the agent's known future goals it has taken in this rollout
    unfixed: np.ndarray  # (n,) bool, all False
    env_rng: np.ndarray  # (1,) uint64, the collision rule's draws


class Edges(NamedTuple):
    """The search tree: statistics per (node, action) edge; node 0 is the root (level 0)."""

    child: np.ndarray  # (N, 5) int64, node reached by the edge, or UNEXPANDED
    visits: np.ndarray  # (N, 5) int64
    value_sum: np.ndarray  # (N, 5) float64
    num_nodes: np.ndarray  # (1,) int64
    bounds: np.ndarray  # (2,) float64, min and max return seen (min-max normalisation of the selection)


def make_rollout_scratch(n: int) -> RolloutScratch:
    """Fresh rollout arrays for n agents."""
    pair = lambda: np.zeros((n, 2), dtype=np.int64)  # noqa: E731
    flags = lambda: np.zeros(n, dtype=np.bool_)  # noqa: E731
    return RolloutScratch(
        pair(),
        pair(),
        pair(),
        flags(),
        flags(),
        np.zeros(n, dtype=np.int64),
        np.zeros(n, dtype=np.int64),
        flags(),
        flags(),
        np.zeros(n, dtype=np.float64),
        np.zeros(n, dtype=np.int64),
        flags(),
        np.zeros(1, dtype=np.uint64),
    )


def make_edges(nodes: int) -> Edges:
    """An empty tree with room for `nodes` nodes (one per iteration at most, plus the root)."""
    return Edges(
        np.full((nodes, 5), UNEXPANDED, dtype=np.int64),
        np.zeros((nodes, 5), dtype=np.int64),
        np.zeros((nodes, 5), dtype=np.float64),
        np.ones(1, dtype=np.int64),
        np.array([np.inf, -np.inf]),
    )


@njit(cache=True)
def cached_table(free, goal_tables, r, c):
    """The cache slot of the BFS table to (r, c), computed on a miss; NO_SLOT when the cache is full."""
    cols = free.shape[1]
    s = goal_tables.slot[r * cols + c]
    if s != NO_SLOT:
        return s
    s = goal_tables.used[0]
    if s >= goal_tables.tables.shape[0]:
        return NO_SLOT
    bfs_into(free, r, c, goal_tables.tables[s], goal_tables.queue, UNREACHABLE)
    goal_tables.slot[r * cols + c] = s
    goal_tables.used[0] = s + 1
    return s


@njit(cache=True)
def _draw_goal(goal_tables, cols, r, c, rng):
    """A cell of (r, c)'s component other than (r, c), uniformly (as the env draws, from our own generator);
    (r, c) itself when its component has no other cell."""
    j = goal_tables.comp_of[r * cols + c]
    start, size = goal_tables.comp_offsets[j], goal_tables.comp_offsets[j + 1] - goal_tables.comp_offsets[j]
    if size <= 1:
        return r, c
    while True:
        k = start + random_below(rng, size)
        gr, gc = goal_tables.comp_cells[k, 0], goal_tables.comp_cells[k, 1]
        if gr != r or gc != c:
            return gr, gc


@njit(cache=True)
def _next_goal(free, dist, goal_tables, sim, true_goals, future, resample, i, rng):
    """Agent i reached its goal in a rollout: give it its next one (its next known future goal, else, with
    `resample`, one drawn from `rng`) and put that goal's table in dist[i]; False (the agent parks) when it
    has none or the cache cannot hold the tables needed."""
    cols = free.shape[1]
    known = sim.known[i] < future.shape[1]
    if not known and not resample:
        return False
    if not sim.touched[i] and cached_table(free, goal_tables, true_goals[i, 0], true_goals[i, 1]) == NO_SLOT:
        return False  # its own table could not be put back afterwards
    if known:
        gr, gc = future[i, sim.known[i], 0], future[i, sim.known[i], 1]
        sim.known[i] += 1
    else:
        gr, gc = _draw_goal(goal_tables, cols, sim.positions[i, 0], sim.positions[i, 1], rng)
        if gr == sim.positions[i, 0] and gc == sim.positions[i, 1]:
            return False
    s = cached_table(free, goal_tables, gr, gc)
    if s == NO_SLOT:
        return False
    dist[i, :, :] = goal_tables.tables[s]
    sim.touched[i] = True
    sim.goals[i, 0], sim.goals[i, 1] = gr, gc
    return True


@njit(cache=True)
def _priority_order(sim, tie, step, order):
    """The active agents from the highest ElapsedPriorities priority down into `order`; returns how many."""
    n = sim.positions.shape[0]
    for i in range(n):
        sim.key[i] = -((step - sim.last[i]) + tie[i]) if sim.active[i] else np.inf
    ranked = np.argsort(sim.key, kind="mergesort")
    m = 0
    for q in range(n):
        if sim.active[ranked[q]]:
            order[m] = ranked[q]
            m += 1
    return m


@njit(cache=True)
def rollout_value(
    free,
    moves,
    num_moves,
    dist,
    goal_tables,
    collision,
    on_target,
    positions,
    goals,
    future,
    active,
    last,
    tie,
    step,
    max_steps,
    first_actions,
    horizon,
    gamma,
    progress,
    resample,
    rng,
    pscratch,
    ws,
    sim,
    order,
):
    """The discounted score of playing `first_actions` from the state (positions, goals, active, last: the
    priorities' last goal steps, at `step`) and then PIBT for the rest of `horizon` steps (not past
    `max_steps`): per step, each arrival scores 1 plus `progress` per cell each agent came nearer its goal
    (classic "nothing": leaving a goal costs the arrival back). `future` (n, k, 2): each agent's next k known
    goals, taken in turn on arrivals (k = 0: none known). `dist` is left as it was; `rng` advances."""
    n = positions.shape[0]
    sim.positions[:] = positions
    sim.goals[:] = goals
    sim.active[:] = active
    sim.last[:] = last
    sim.actions[:] = first_actions
    for i in range(n):
        sim.done[i] = False
        sim.touched[i] = False
        sim.known[i] = 0
    total, discount = 0.0, 1.0
    steps = min(horizon, max_steps - step)
    for t in range(steps):
        s = step + t
        if t > 0:
            m = _priority_order(sim, tie, s, order)
            pibt_step(
                free, dist, moves, num_moves, sim.positions, sim.active, order[:m], sim.unfixed, rng, pscratch,
                sim.actions, DISTANCE_ORDER,
            )  # fmt: skip
        sim.prev[:] = sim.positions
        was_active = sim.active.copy() if on_target == FINISH else sim.active
        step_agents(free, sim.goals, sim.positions, sim.active, sim.actions, collision, on_target, sim.env_rng, ws,
                    sim.arrived)  # fmt: skip
        reward = 0.0
        for i in range(n):
            if not was_active[i] or sim.done[i]:
                continue
            r0, c0, r1, c1 = sim.prev[i, 0], sim.prev[i, 1], sim.positions[i, 0], sim.positions[i, 1]
            reward += progress * float(dist[i, r0, c0] - dist[i, r1, c1])
            at_goal = r1 == sim.goals[i, 0] and c1 == sim.goals[i, 1]
            was_at_goal = r0 == sim.goals[i, 0] and c0 == sim.goals[i, 1]
            if on_target == NOTHING and was_at_goal and not at_goal:
                reward -= 1.0
            if not at_goal:
                continue
            sim.last[i] = s + 1
            if was_at_goal:
                continue  # "nothing": stayed on it
            reward += 1.0
            if on_target == FINISH or (on_target == RESTART and not _next_goal(
                    free, dist, goal_tables, sim, goals, future, resample, i, rng)):  # fmt: skip
                sim.done[i] = True  # off the grid, or parked at its goal for the rest of the rollout
        total += discount * reward
        discount *= gamma
    for i in range(n):
        if sim.touched[i]:
            dist[i, :, :] = goal_tables.tables[goal_tables.slot[goals[i, 0] * free.shape[1] + goals[i, 1]]]
    return total


@njit(cache=True)
def _valid_moves(free, moves, num_moves, positions, tree, level, chosen, claimed, stamp, out):
    """The moves of agent tree[level] that no agent above it claimed the target of or swaps with, into `out`;
    returns how many. `claimed[cell] == stamp` marks the targets of levels above."""
    cols = free.shape[1]
    a = tree[level]
    r0, c0 = positions[a, 0], positions[a, 1]
    count = 0
    for j in range(num_moves[r0, c0]):
        act = moves[r0, c0, j]
        r, c = r0 + MOVES[act, 0], c0 + MOVES[act, 1]
        if claimed[r * cols + c] == stamp:
            continue
        swap = False
        for up in range(level):
            b = tree[up]
            if positions[b, 0] == r and positions[b, 1] == c:
                br, bc = r + MOVES[chosen[up], 0], c + MOVES[chosen[up], 1]
                swap = br == r0 and bc == c0
                break
        if not swap:
            out[count] = act
            count += 1
    return count


@njit(cache=True)
def _select(edges, node, valid, count, default, c_p, prior_default):
    """PUCT over the node's valid moves: min-max normalised edge means (unvisited: the node's mean), the prior
    `prior_default` on the default move and the rest shared evenly."""
    lo, hi = edges.bounds[0], edges.bounds[1]
    span = hi - lo if hi > lo else 1.0
    node_visits, node_sum = 0, 0.0
    for a in range(5):
        node_visits += edges.visits[node, a]
        node_sum += edges.value_sum[node, a]
    fpu = (node_sum / node_visits - lo) / span if node_visits > 0 and hi > lo else 0.0
    root_n = np.sqrt(float(node_visits))
    best, best_score = valid[0], -np.inf
    has_default = False
    for j in range(count):
        has_default |= valid[j] == default
    for j in range(count):
        a = valid[j]
        if count == 1:
            p = 1.0
        elif has_default:
            p = prior_default if a == default else (1.0 - prior_default) / (count - 1)
        else:
            p = 1.0 / count
        v = edges.visits[node, a]
        q = (edges.value_sum[node, a] / v - lo) / span if v > 0 else fpu
        score = q + c_p * p * root_n / (1.0 + v)
        if score > best_score:
            best, best_score = a, score
    return best


@njit(cache=True)
def fill_actions(free, dist, moves, num_moves, positions, active, order, fixed, fill_seed, pscratch, actions):
    """PIBT's joint action around the agents with `fixed` (their actions already in `actions`), its tie draws
    from `fill_seed`, so that it is a function of the fixed agents' actions."""
    rng = np.zeros(1, dtype=np.uint64)
    rng[0] = fill_seed
    pibt_step(free, dist, moves, num_moves, positions, active, order, fixed, rng, pscratch, actions, DISTANCE_ORDER)


@njit(cache=True)
def tree_iterations(
    free,
    moves,
    num_moves,
    dist,
    goal_tables,
    collision,
    on_target,
    positions,
    goals,
    future,
    active,
    last,
    tie,
    step,
    max_steps,
    order,
    tree,
    default,
    fill_seed,
    seeds,
    first,
    stop,
    horizon,
    gamma,
    progress,
    resample,
    c_p,
    prior_default,
    edges,
    claimed,
    pscratch,
    ws,
    sim,
):
    """Iterations first..stop-1 of the search over the tree agents' moves (edges updated in place).

    Iteration i descends from the root by PUCT (`default` (n,): the moves preferred a priori, PIBT's), stops at
    the first edge not visited yet (making a node for it below, if a level is left), fills the other agents
    by PIBT around the decided ones, plays the joint action out with the rollout generator seeded by
    `seeds[i % len(seeds)]` (common random numbers across the tree) and backs the return up the edges."""
    n = positions.shape[0]
    k = tree.shape[0]
    cols = free.shape[1]
    fixed = np.zeros(n, dtype=np.bool_)
    actions = np.zeros(n, dtype=np.int64)
    chosen = np.zeros(k, dtype=np.int64)
    path = np.zeros(k, dtype=np.int64)
    valid = np.zeros(5, dtype=np.int64)
    rollout_order = np.zeros(n, dtype=np.int64)
    rng = np.zeros(1, dtype=np.uint64)
    for it in range(first, stop):
        stamp = it + 1
        node, depth = 0, 0
        while depth < k:
            a = tree[depth]
            count = _valid_moves(free, moves, num_moves, positions, tree, depth, chosen, claimed, stamp, valid)
            if count == 0:  # boxed in by the levels above: it waits, and the env's rule sorts it out
                valid[0] = 0
                count = 1
            act = _select(edges, node, valid, count, default[a], c_p, prior_default)
            chosen[depth] = act
            path[depth] = node
            r, c = positions[a, 0] + MOVES[act, 0], positions[a, 1] + MOVES[act, 1]
            claimed[r * cols + c] = stamp
            depth += 1
            if edges.visits[node, act] == 0:
                if depth < k and edges.num_nodes[0] < edges.child.shape[0]:
                    edges.child[node, act] = edges.num_nodes[0]
                    edges.num_nodes[0] += 1
                break
            nxt = edges.child[node, act]
            if nxt == UNEXPANDED:
                break
            node = nxt
        for i in range(n):
            fixed[i] = False
        for d in range(depth):
            fixed[tree[d]] = True
            actions[tree[d]] = chosen[d]
        fill_actions(free, dist, moves, num_moves, positions, active, order, fixed, fill_seed, pscratch, actions)
        rng[0] = seeds[it % seeds.shape[0]]
        value = rollout_value(
            free, moves, num_moves, dist, goal_tables, collision, on_target, positions, goals, future, active, last,
            tie, step, max_steps, actions, horizon, gamma, progress, resample, rng, pscratch, ws, sim,
            rollout_order,
        )  # fmt: skip
        edges.bounds[0] = min(edges.bounds[0], value)
        edges.bounds[1] = max(edges.bounds[1], value)
        for d in range(depth):
            edges.visits[path[d], chosen[d]] += 1
            edges.value_sum[path[d], chosen[d]] += value


@njit(cache=True)
def best_moves(edges, tree, out):
    """The most visited move at each level along the most visited path (ties: the lower action), into
    `out`; returns the levels the path decides (below them PIBT fills in)."""
    node = 0
    for d in range(tree.shape[0]):
        best, most = -1, 0
        for a in range(5):
            if edges.visits[node, a] > most:
                best, most = a, edges.visits[node, a]
        if best < 0:
            return d
        out[d] = best
        node = edges.child[node, best]
        if node == UNEXPANDED:
            return d + 1
    return tree.shape[0]


@njit(cache=True)
def paired_values(
    free, moves, num_moves, dist, goal_tables, collision, on_target, positions, goals, future, active, last, tie,
    step, max_steps, candidates, seeds, horizon, gamma, progress, resample, pscratch, ws, sim,
):  # fmt: skip
    """(c, runs) returns of each candidate joint action (rows of `candidates`) over the same rollout seeds."""
    out = np.zeros((candidates.shape[0], seeds.shape[0]))
    order = np.zeros(positions.shape[0], dtype=np.int64)
    rng = np.zeros(1, dtype=np.uint64)
    for j in range(seeds.shape[0]):
        for c in range(candidates.shape[0]):
            rng[0] = seeds[j]
            out[c, j] = rollout_value(
                free, moves, num_moves, dist, goal_tables, collision, on_target, positions, goals, future, active,
                last, tie, step, max_steps, candidates[c], horizon, gamma, progress, resample, rng, pscratch, ws,
                sim, order,
            )  # fmt: skip
    return out


@njit(cache=True)
def draw_seeds(rng, count):
    """`count` rollout seeds from the planner's generator."""
    out = np.zeros(count, dtype=np.uint64)
    for j in range(count):
        out[j] = random_u64(rng)
    return out


def make_scratches(rows: int, cols: int, n: int):
    """(PIBT scratch, env workspace, rollout scratch) for one map size and team."""
    return make_pibt_scratch(rows, cols, n), make_workspace(rows, cols, n), make_rollout_scratch(n)
