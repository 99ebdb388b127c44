"""`LaCAMPolicy` and `lacam_search`: LaCAM (Okumura, "LaCAM: Search-Based Algorithm for Quick Multi-Agent
Pathfinding", AAAI 2023) and, with `anytime=True`, LaCAM* (Okumura, "Improving LaCAM for Scalable
Eventually Optimal Multi-Agent Pathfinding", IJCAI 2023), compiled. We learned from Okumura's papers and
his lacam3 sources and wrote our own; docs/lacam.md describes what we kept and what we left out.

Classic MAPF: every agent moves to a neighbour or waits each step, no two agents share a cell, no two swap
cells, and the plan ends when every agent stands on its goal (agents that left the grid, the inactive
ones under `on_target="finish"`, block no one; with `finish=True` an agent also leaves the plan when it
steps onto its goal, as the env removes it).

The search, over configurations (one cell per agent):

- **High level.** A depth-first search over configurations: `open` is a stack, `table` a hash table of the
  configurations seen. A node keeps its configuration, its parent, its cost from the root (the sum of
  loss: per step, the agents not resting on their goals), its heuristic (the sum of the agents' BFS
  distances to their goals; 0 exactly at the goal configuration), PIBT-like priorities and a queue of
  constraints still to try.
- **Low level (lazy constraint tree).** A constraint fixes the next cell of the first `depth` agents in
  the node's priority order. The queue starts with the empty constraint; each constraint taken from the
  front adds, for the next agent in the order, one child per cell it could take next (its own and its
  free neighbours, shuffled), at the back. So the tree is breadth-first and grows only as the search asks.
- **Configuration generator.** PIBT (`_pibt`, the same priority inheritance with backtracking as
  `policies.pibt.pibt_step`, on flat cells) moves the unconstrained agents around the constrained ones, in
  the node's priority order; candidates sorted by distance to the goal, ties by one 64-bit draw each. With
  the swap technique of LaCAM*'s paper (`_swap_partner`), an agent that faces another in a corridor where
  they must pass each other backs away and pulls the other along until there is room to swap. Without
  `rotations` no cycle of agents may move into each other's cells. It fails (no successor from this
  constraint) when constraints conflict or an agent finds no cell.
- **Iteration.** Look at the top node: at the goal, stop (LaCAM*: record it and go on); with no
  constraint left, pop it; else take its next constraint, grow the constraint tree one level, generate a
  configuration; a new one becomes a node on top of the stack, a known one goes on top again (LaCAM*: it
  also becomes a neighbour, and cheaper costs spread through the neighbours, Dijkstra-style, `_rewire`).
  LaCAM* prunes nodes whose cost plus heuristic cannot beat the best solution and stops when the stack
  is empty (the cost is then optimal) or the budget ends. As lacam3 does, it also jumps: a known
  configuration sends it back to the root instead with chance RANDOM_RESTART, and once a solution is
  known a random node of the stack goes on top with chance RANDOM_TOP per iteration.
- **Priorities.** At the root 0 for everyone (or the caller's `priority`), ties by the distance from the
  start (farther first), then by index; a child's agent gets its parent's priority + 1 unless it stands on its goal (then 0).

Every array lives in a `SearchTree` (growable: the compiled `_search` returns `NEED_ROOM` at an iteration
boundary, the Python side doubles what is short and calls again), so the search also stops between two
iterations to check the clock (`time_budget`). Everything random comes from one SplitMix64 generator
(`envs.random`): same seed, same plan, as long as the time budget does not bind. The plain-Python
`policies.lacam_reference.reference_lacam` runs the same search step by step (the oracle of the tests).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from envs.grid_tables import UNREACHABLE, goal_distances
from envs.random import new_rng, random_below, random_u64, random_unit, shuffle
from envs.rules import FINISH, MOVES, SOFT
from envs.settings import EnvSettings
from envs.state import first_off_map
from policies.base import (
    Continuity,
    EpisodeTracker,
    PolicyError,
    check_seed,
    checked_cells,
    checked_map_and_goals,
)
from policies.interface import AgentInput, AgentInterface
from policies.linear_policy import checked_weights, linear_keys, load_linear
from policies.lns import check_refine_budget, refine_plan
from policies.pibt import PIBTPolicy
from policies.plan_execution import PlanExecution

GONE = -1  # the cell of an agent that is off the grid (finished)
UNSET = -2  # next cell not picked yet
NOBODY = -1  # no agent in a cell
NO_NODE = -1  # no parent / no goal found yet
NO_LINK = -1  # end of a constraint queue or a neighbour list
EMPTY_SLOT = -1  # a free slot of the hash table

# what `_search` returns
RUNNING = 0  # the iterations asked for are done, the search goes on
NEED_ROOM = 1  # an array is too small for the next iteration: grow (`_grow`) and call again
FOUND = 2  # LaCAM: the goal configuration is on top of the stack
EXHAUSTED = 3  # the stack is empty: no solution, or (LaCAM*, one found) the best one is optimal
NODE_LIMIT = 4  # a new node was needed but `node_limit` nodes exist

# slots of `SearchTree.counts`
NODES, CONSTRAINTS, EDGES, OPEN_SIZE, GOAL, BEST, ITERATIONS, ORDER_NODE, ORDER_SIZE, STAMP, FIRST_COST = range(11)
NUM_COUNTS = 11

RANDOM_TOP = 0.01  # LaCAM*, once a solution is known: chance per iteration that a random node goes on top
RANDOM_RESTART = 0.1  # LaCAM*: chance that a known configuration sends the search back to the root instead
CHUNK = 256  # iterations per compiled call between two looks at the clock
_HASH_START = np.uint64(0x9E3779B97F4A7C15)
_HASH_MULT = np.uint64(0x100000001B3)


class SearchWorld(NamedTuple):
    """The static arrays of one instance, on flat cells (row * cols + col)."""

    targets: np.ndarray  # (cells, 5) int64, the cells one step reaches from each cell: its own first, then
    #                      its free neighbours in action order (up, down, left, right)
    num_targets: np.ndarray  # (cells,) int64, how many of `targets[cell]` are valid
    dist: np.ndarray  # (n, cells) int64, BFS distance of each cell to each agent's goal
    goals: np.ndarray  # (n,) int64, each agent's goal cell
    rank: np.ndarray  # (n,) int64, 0..n-1: the root's tie order (farther from the goal first, then index)


class SearchParams(NamedTuple):
    """The switches of one search."""

    finish: bool  # an agent leaves the grid when it steps onto its goal
    anytime: bool  # LaCAM*: go on after the first solution
    rotations: bool  # cycles of agents moving into each other's cells are allowed (the soft rule runs them)
    swap: bool  # PIBT's swap technique (LaCAM*'s paper) for agents that must pass each other in corridors
    node_limit: int  # most nodes (configurations) the search may create


class SearchTree(NamedTuple):
    """The whole state of one search; node 0 is the root. H, C, E, S, T grow by doubling (`_grow`)."""

    config: np.ndarray  # (H, n) int32, each agent's cell in the node's configuration, GONE if off the grid
    priority: np.ndarray  # (H, n) int32, each agent's priority (steps away from its goal, see the docstring)
    parent: np.ndarray  # (H,) int64, the node it was reached from on its cheapest known path, NO_NODE at the root
    cost: np.ndarray  # (H,) int64, sum of loss from the root along `parent`
    heuristic: np.ndarray  # (H,) int64, sum of the agents' distances to their goals
    key: np.ndarray  # (H,) uint64, hash of the configuration
    queue_head: np.ndarray  # (H,) int64, the node's next constraint to try, NO_LINK when none is left
    queue_tail: np.ndarray  # (H,) int64, its last constraint
    first_edge: np.ndarray  # (H,) int64, LaCAM*: head of the node's neighbour list, NO_LINK
    in_queue: np.ndarray  # (H,) bool, LaCAM*: node waiting in `relax` (all False between iterations)
    improved: np.ndarray  # (H,) bool, LaCAM*: node's cost dropped in this rewiring (all False between)
    relax: np.ndarray  # (H,) int64, LaCAM*: FIFO of the rewiring (circular)
    changed: np.ndarray  # (H,) int64, LaCAM*: the nodes whose cost dropped in this rewiring, in order
    c_parent: np.ndarray  # (C,) int64, the constraint this one extends, NO_LINK for a node's empty constraint
    c_agent: np.ndarray  # (C,) int64, the agent it fixes (its depth-th in the node's order)
    c_cell: np.ndarray  # (C,) int64, the cell it fixes that agent to
    c_depth: np.ndarray  # (C,) int64, how many agents the chain fixes
    c_next: np.ndarray  # (C,) int64, the next constraint in the node's queue, NO_LINK
    e_to: np.ndarray  # (E,) int64, LaCAM*: the neighbour an edge leads to
    e_next: np.ndarray  # (E,) int64, LaCAM*: the next edge of the same node, NO_LINK
    open: np.ndarray  # (S,) int64, the stack of nodes (top last); a node may be on it several times
    table: np.ndarray  # (T,) int64, T a power of two: node per slot or EMPTY_SLOT (linear probing)
    counts: np.ndarray  # (NUM_COUNTS,) int64, the counters named above (NODES, ...)


class SearchScratch(NamedTuple):
    """Working arrays of one configuration generation (nothing in them outlives a call)."""

    order: np.ndarray  # (n,) int64, the agents of node counts[ORDER_NODE], highest priority first
    order_key: np.ndarray  # (n,) int64
    next_cell: np.ndarray  # (n,) int64, the configuration being generated (UNSET, GONE or a cell)
    now: np.ndarray  # (cells,) int64, agent in each cell of the node's configuration (valid where stamped)
    now_stamp: np.ndarray  # (cells,) int64
    claimed: np.ndarray  # (cells,) int64, agent that claimed each cell for the next step (valid where stamped)
    claimed_stamp: np.ndarray  # (cells,) int64
    candidates: np.ndarray  # (n, 5) int64, an agent's candidate cells, best first
    tie: np.ndarray  # (5,) uint64, the tie-break draws of the candidates being sorted
    stack: np.ndarray  # (n,) int64, PIBT's agents whose pick is under way
    next_k: np.ndarray  # (n,) int64, index of the next candidate of each agent on the stack
    partner: np.ndarray  # (n,) int64, the agent each agent on the stack swaps with, or NOBODY
    cells: np.ndarray  # (5,) int64, the shuffled cells of a new constraint level


class LearnedOrder(NamedTuple):
    """A linear policy's candidate order for PIBT (`lacam_search`'s `weights`) and its working arrays. Apart from
    SearchWorld and SearchScratch, which the generator's helpers take by value: every array more in those
    made the distance-ordered search slower (benchmarks/lacam_time.py)."""

    weights: np.ndarray  # (W,) float64, the policy's weights; W = 0: the distance order
    free: np.ndarray  # (rows, cols) bool, the map
    dist: np.ndarray  # (n, rows, cols) int64, BFS distances to the goals
    goals: np.ndarray  # (n, 2) int64
    keys: np.ndarray  # (n, 5) float64, every agent's key per action in the configuration being expanded
    positions: np.ndarray  # (n, 2) int64, that configuration as (row, col)
    active: np.ndarray  # (n,) bool, the agents on the grid in it
    occupancy: np.ndarray  # (cells,) int64, all NOBODY between calls


def make_world(free: np.ndarray, goals: np.ndarray, dist: np.ndarray, starts: np.ndarray) -> SearchWorld:
    """The `SearchWorld` of a map (`free`), goals ((n, 2)), their BFS tables ((n, rows, cols)) and a start config
    (flat cells, GONE for agents off the grid): its distances decide the root's tie order."""
    rows, cols = free.shape
    cells = rows * cols
    targets = np.zeros((cells, 5), dtype=np.int64)
    num_targets = np.zeros(cells, dtype=np.int64)
    _fill_targets(np.ascontiguousarray(free, dtype=np.bool_), targets, num_targets)
    flat = np.ascontiguousarray(dist.reshape(len(goals), cells), dtype=np.int64)
    goal_cells = (goals[:, 0] * cols + goals[:, 1]).astype(np.int64)
    start_dist = np.array([flat[i, c] if c != GONE else 0 for i, c in enumerate(starts)], dtype=np.int64)
    by_rank = np.lexsort((np.arange(len(goals)), -start_dist))  # farther first, then index
    rank = np.empty(len(goals), dtype=np.int64)
    rank[by_rank] = np.arange(len(goals))
    return SearchWorld(targets, num_targets, flat, goal_cells, rank)


def make_order(free: np.ndarray, goals: np.ndarray, dist: np.ndarray, weights: np.ndarray | None) -> LearnedOrder:
    """The `LearnedOrder` of `weights` (None: the distance order, empty arrays) on a map, its goals and BFS tables."""
    n = len(goals) if weights is not None else 0
    cells = free.size if weights is not None else 0
    return LearnedOrder(
        weights=np.zeros(0) if weights is None else np.ascontiguousarray(weights, dtype=np.float64),
        free=np.ascontiguousarray(free, dtype=np.bool_),
        dist=np.ascontiguousarray(dist, dtype=np.int64),
        goals=np.ascontiguousarray(goals, dtype=np.int64),
        keys=np.zeros((n, 5), dtype=np.float64),
        positions=np.zeros((n, 2), dtype=np.int64),
        active=np.zeros(n, dtype=np.bool_),
        occupancy=np.full(cells, NOBODY, dtype=np.int64),
    )


@njit(cache=True)
def _fill_targets(free, targets, num_targets):
    rows, cols = free.shape
    for r in range(rows):
        for c in range(cols):
            cell = r * cols + c
            targets[cell, 0] = cell
            k = 1
            for a in range(1, 5):
                nr, nc = r + MOVES[a, 0], c + MOVES[a, 1]
                if 0 <= nr < rows and 0 <= nc < cols and free[nr, nc]:
                    targets[cell, k] = nr * cols + nc
                    k += 1
            num_targets[cell] = k if free[r, c] else 0


def make_tree(num_agents: int, nodes: int = 256) -> SearchTree:
    """An empty `SearchTree` with room for `nodes` nodes (it grows as needed)."""
    h, c, e, s, t = nodes, 8 * nodes, 4 * nodes, 4 * nodes, 4 * nodes
    t = 1 << max(4, (t - 1).bit_length())
    return SearchTree(
        config=np.zeros((h, num_agents), dtype=np.int32),
        priority=np.zeros((h, num_agents), dtype=np.int32),
        parent=np.zeros(h, dtype=np.int64),
        cost=np.zeros(h, dtype=np.int64),
        heuristic=np.zeros(h, dtype=np.int64),
        key=np.zeros(h, dtype=np.uint64),
        queue_head=np.zeros(h, dtype=np.int64),
        queue_tail=np.zeros(h, dtype=np.int64),
        first_edge=np.zeros(h, dtype=np.int64),
        in_queue=np.zeros(h, dtype=np.bool_),
        improved=np.zeros(h, dtype=np.bool_),
        relax=np.zeros(h, dtype=np.int64),
        changed=np.zeros(h, dtype=np.int64),
        c_parent=np.zeros(c, dtype=np.int64),
        c_agent=np.zeros(c, dtype=np.int64),
        c_cell=np.zeros(c, dtype=np.int64),
        c_depth=np.zeros(c, dtype=np.int64),
        c_next=np.zeros(c, dtype=np.int64),
        e_to=np.zeros(e, dtype=np.int64),
        e_next=np.zeros(e, dtype=np.int64),
        open=np.zeros(s, dtype=np.int64),
        table=np.full(t, EMPTY_SLOT, dtype=np.int64),
        counts=np.zeros(NUM_COUNTS, dtype=np.int64),
    )


def make_scratch(num_agents: int, cells: int) -> SearchScratch:
    """Fresh generator arrays for `num_agents` agents on `cells` cells."""
    return SearchScratch(
        order=np.zeros(num_agents, dtype=np.int64),
        order_key=np.zeros(num_agents, dtype=np.int64),
        next_cell=np.zeros(num_agents, dtype=np.int64),
        now=np.zeros(cells, dtype=np.int64),
        now_stamp=np.zeros(cells, dtype=np.int64),
        claimed=np.zeros(cells, dtype=np.int64),
        claimed_stamp=np.zeros(cells, dtype=np.int64),
        candidates=np.zeros((num_agents, 5), dtype=np.int64),
        tie=np.zeros(5, dtype=np.uint64),
        stack=np.zeros(num_agents, dtype=np.int64),
        next_k=np.zeros(num_agents, dtype=np.int64),
        partner=np.zeros(num_agents, dtype=np.int64),
        cells=np.zeros(5, dtype=np.int64),
    )


# --- small pieces ---------------------------------------------------------------------------------


@njit(cache=True)
def _shortage(tree):
    """Bit mask of the arrays too small for one more iteration: 1 nodes, 2 constraints, 4 edges, 8 open, 16 table."""
    counts = tree.counts
    nodes = counts[NODES]
    short = 0
    if nodes + 1 > tree.parent.shape[0]:
        short |= 1
    if counts[CONSTRAINTS] + 6 > tree.c_parent.shape[0]:
        short |= 2
    if counts[EDGES] + 4 > tree.e_to.shape[0]:
        short |= 4
    if counts[OPEN_SIZE] + nodes + 2 > tree.open.shape[0]:
        short |= 8
    if 2 * (nodes + 1) > tree.table.shape[0]:
        short |= 16
    return short


@njit(cache=True, inline="always")
def _hash(cells):
    h = _HASH_START
    for i in range(cells.shape[0]):
        h = (h ^ np.uint64(cells[i] + 2)) * _HASH_MULT
    h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return h ^ (h >> np.uint64(31))


@njit(cache=True, inline="always")
def _same(config_row, cells):
    for i in range(cells.shape[0]):
        if config_row[i] != cells[i]:
            return False
    return True


@njit(cache=True)
def _find(tree, key, cells):
    """The node holding configuration `cells` (hash `key`), or NO_NODE."""
    table = tree.table
    last = table.shape[0] - 1
    slot = np.int64(key & np.uint64(last))
    while table[slot] != EMPTY_SLOT:
        node = table[slot]
        if tree.key[node] == key and _same(tree.config[node], cells):
            return node
        slot = (slot + 1) & last
    return NO_NODE


@njit(cache=True)
def _insert(table, key, node):
    last = table.shape[0] - 1
    slot = np.int64(key & np.uint64(last))
    while table[slot] != EMPTY_SLOT:
        slot = (slot + 1) & last
    table[slot] = node


@njit(cache=True)
def _refill_table(tree):
    for node in range(tree.counts[NODES]):
        _insert(tree.table, tree.key[node], node)


@njit(cache=True, inline="always")
def _edge_cost(world, a, b):
    """Sum of loss of one step from configuration a to b: the agents on the grid in a not resting on their goal."""
    cost = 0
    for i in range(a.shape[0]):
        if a[i] != GONE and (a[i] != world.goals[i] or b[i] != world.goals[i]):
            cost += 1
    return cost


@njit(cache=True, inline="always")
def _new_constraint(tree, parent, agent, cell, depth):
    counts = tree.counts
    c = counts[CONSTRAINTS]
    counts[CONSTRAINTS] = c + 1
    tree.c_parent[c] = parent
    tree.c_agent[c] = agent
    tree.c_cell[c] = cell
    tree.c_depth[c] = depth
    tree.c_next[c] = NO_LINK
    return c


@njit(cache=True, inline="always")
def _connect(tree, a, b):
    """LaCAM*: make b a neighbour of a (once)."""
    e = tree.first_edge[a]
    while e != NO_LINK:
        if tree.e_to[e] == b:
            return
        e = tree.e_next[e]
    k = tree.counts[EDGES]
    tree.counts[EDGES] = k + 1
    tree.e_to[k] = b
    tree.e_next[k] = tree.first_edge[a]
    tree.first_edge[a] = k


@njit(cache=True, inline="always")
def _push(tree, node):
    size = tree.counts[OPEN_SIZE]
    tree.open[size] = node
    tree.counts[OPEN_SIZE] = size + 1


@njit(cache=True)
def _add_node(world, tree, cells, key, parent, anytime, undirected):
    """Node for configuration `cells` reached from `parent` (NO_NODE: the root, whose priorities the caller
    sets); returns its index."""
    counts = tree.counts
    node = counts[NODES]
    counts[NODES] = node + 1
    n = cells.shape[0]
    h = 0
    for i in range(n):
        tree.config[node, i] = cells[i]
        at_goal = cells[i] == GONE or world.dist[i, cells[i]] == 0
        if cells[i] != GONE:
            h += world.dist[i, cells[i]]
        if parent == NO_NODE:
            continue
        tree.priority[node, i] = 0 if at_goal else tree.priority[parent, i] + 1
    tree.parent[node] = parent
    tree.cost[node] = 0 if parent == NO_NODE else tree.cost[parent] + _edge_cost(world, tree.config[parent], cells)
    tree.heuristic[node] = h
    tree.key[node] = key
    c = _new_constraint(tree, NO_LINK, NOBODY, GONE, 0)
    tree.queue_head[node] = c
    tree.queue_tail[node] = c
    tree.first_edge[node] = NO_LINK
    _insert(tree.table, key, node)
    best = counts[BEST]
    if best == NO_NODE or h < tree.heuristic[best]:
        counts[BEST] = node
    if anytime and parent != NO_NODE:
        _connect(tree, parent, node)
        if undirected:
            _connect(tree, node, parent)
    return node


@njit(cache=True)
def start_search(world, tree, cells, priority):
    """Put the root (configuration `cells`, flat cells or GONE; agents' `priority` (n,) int) on an empty tree."""
    counts = tree.counts
    counts[:] = 0
    counts[GOAL] = NO_NODE
    counts[BEST] = NO_NODE
    counts[ORDER_NODE] = NO_NODE
    counts[FIRST_COST] = -1
    tree.table[:] = EMPTY_SLOT
    root = _add_node(world, tree, cells, _hash(cells), NO_NODE, False, False)
    tree.priority[root, :] = priority
    _push(tree, root)


@njit(cache=True, inline="always")
def _load_order(world, tree, scratch, node):
    """scratch.order: the agents on the grid in `node`, highest priority first (ties by the root's rank)."""
    counts = tree.counts
    if counts[ORDER_NODE] == node:
        return
    n = world.goals.shape[0]
    key = scratch.order_key
    m = 0
    for i in range(n):
        if tree.config[node, i] == GONE:
            key[i] = 2 * n
        else:
            key[i] = world.rank[i] - np.int64(tree.priority[node, i]) * n
            m += 1
    scratch.order[:] = np.argsort(key)
    counts[ORDER_NODE] = node
    counts[ORDER_SIZE] = m


# --- the configuration generator --------------------------------------------------------------------


@njit(cache=True, inline="always")
def _action_to(here, cell, cols):
    """The action (`envs.rules.MOVES` order: wait, up, down, left, right) that moves from `here` to its neighbour
    or own cell `cell`."""
    step = cell - here
    if step == 0:
        return 0
    if step == -cols:
        return 1
    if step == cols:
        return 2
    return 3 if step == -1 else 4


@njit(cache=True)
def _learned_keys(world, order, here_of):
    """order.keys[i, j]: minus the linear policy's score of agent i moving to `world.targets[here_of[i], j]`, in
    the configuration `here_of` (the policy's features read there; GONE agents are off the grid)."""
    cols = order.free.shape[1]
    n = here_of.shape[0]
    for i in range(n):
        order.active[i] = here_of[i] != GONE
        order.positions[i, 0] = max(here_of[i], 0) // cols
        order.positions[i, 1] = max(here_of[i], 0) % cols
    linear_keys(
        order.free, order.dist, order.occupancy, order.positions, order.goals, order.active, order.weights, order.keys
    )
    by_target = np.empty(5)
    for i in range(n):  # from action order to the order of world.targets
        here = here_of[i]
        if here == GONE:
            continue
        count = world.num_targets[here]
        for j in range(count):
            by_target[j] = order.keys[i, _action_to(here, world.targets[here, j], cols)]
        for j in range(count):
            order.keys[i, j] = by_target[j]


@njit(cache=True, inline="always")
def _claimed_by(scratch, cell, stamp):
    return scratch.claimed[cell] if scratch.claimed_stamp[cell] == stamp else NOBODY


@njit(cache=True, inline="always")
def _occupant(scratch, cell, stamp):
    return scratch.now[cell] if scratch.now_stamp[cell] == stamp else NOBODY


@njit(cache=True, inline="always")
def _claim(scratch, cell, agent, stamp):
    scratch.claimed[cell] = agent
    scratch.claimed_stamp[cell] = stamp
    scratch.next_cell[agent] = cell


@njit(cache=True, inline="always")
def _closes_cycle(here_of, scratch, stamp, agent, other):
    """Would `agent` moving into the cell of `other` close a cycle: other moves into the cell of a third, ...,
    and the last into agent's cell? (A swap is the cycle of two.)"""
    picked = scratch.next_cell
    x = other
    for _ in range(here_of.shape[0]):
        if x == agent:
            return True
        if x == NOBODY or picked[x] == UNSET or picked[x] == here_of[x]:
            return False
        x = _occupant(scratch, picked[x], stamp)
    return False


@njit(cache=True, inline="always")
def _open_ways(world, scratch, stamp, cell, came_from):
    """How many ways lead on from `cell` (its neighbours but `came_from` and dead ends held by an agent on its
    goal), and the last of them."""
    count, last = 0, NOBODY
    for k in range(1, world.num_targets[cell]):
        u = world.targets[cell, k]
        if u == came_from:
            continue
        j = _occupant(scratch, u, stamp)
        if world.num_targets[u] == 2 and j != NOBODY and world.goals[j] == u:
            continue
        count += 1
        last = u
    return count, last


@njit(cache=True)
def _swap_required(world, scratch, stamp, pusher, puller, pusher_cell, puller_cell):
    """Must `pusher` (towards its goal, through puller's cell) and `puller` (the other way) swap: walking the
    corridor ahead of the pusher finds no side way before a dead end, and both want to pass the other."""
    for _ in range(world.num_targets.shape[0]):
        if world.dist[pusher, puller_cell] >= world.dist[pusher, pusher_cell]:
            break
        count, ahead = _open_ways(world, scratch, stamp, puller_cell, pusher_cell)
        if count >= 2:
            return False  # the puller can step aside there
        if count <= 0:
            break
        pusher_cell, puller_cell = puller_cell, ahead
    d = world.dist
    return d[puller, pusher_cell] < d[puller, puller_cell] and (
        d[pusher, pusher_cell] == 0 or d[pusher, puller_cell] < d[pusher, pusher_cell]
    )


@njit(cache=True)
def _swap_possible(world, scratch, stamp, pusher_cell, puller_cell):
    """Is there a side way along the corridor from puller_cell away from pusher_cell, where the two can swap?"""
    origin = pusher_cell
    for _ in range(world.num_targets.shape[0]):
        if puller_cell == origin:
            return False
        count, ahead = _open_ways(world, scratch, stamp, puller_cell, pusher_cell)
        if count >= 2:
            return True
        if count <= 0:
            return False
        pusher_cell, puller_cell = puller_cell, ahead
    return False


@njit(cache=True)
def _swap_partner(world, here_of, scratch, stamp, agent):
    """The agent `agent` must swap with (LaCAM*'s swap technique), or NOBODY: the undecided occupant of its best
    candidate when the two face each other in a corridor; or, clearing the way, a neighbour that needs to get
    past it."""
    here = np.int64(here_of[agent])
    best = scratch.candidates[agent, 0]
    other = _occupant(scratch, best, stamp)
    if (
        other != NOBODY
        and other != agent
        and scratch.next_cell[other] == UNSET
        and _swap_required(world, scratch, stamp, agent, other, here, best)
        and _swap_possible(world, scratch, stamp, best, here)
    ):
        return other
    if best != here:
        for k in range(1, world.num_targets[here]):
            u = world.targets[here, k]
            other = _occupant(scratch, u, stamp)
            if (
                other != NOBODY
                and u != best
                and _swap_required(world, scratch, stamp, other, agent, here, best)
                and _swap_possible(world, scratch, stamp, best, here)
            ):
                return other
    return NOBODY


@njit(cache=True, inline="always")
def _pull(here_of, scratch, stamp, rotations, agent):
    """The swap: `agent` took its first candidate; its partner, undecided, follows it into its cell."""
    partner = scratch.partner[agent]
    if partner == NOBODY or scratch.next_cell[partner] != UNSET:
        return
    here = np.int64(here_of[agent])
    if _claimed_by(scratch, here, stamp) != NOBODY:
        return
    if not rotations and _closes_cycle(here_of, scratch, stamp, partner, agent):
        return
    _claim(scratch, here, partner, stamp)


@njit(cache=True)
def _pibt(world, here_of, scratch, keys, stamp, rng, params, root):
    """PIBT's pick for `root` and those it pushes (explicit stack, as in `policies.pibt.pibt_step`); here_of is
    the node's configuration. Without `params.rotations` no pick may close a cycle of agents each moving into
    the next one's cell; with `params.swap`, an agent that must swap with another in a corridor backs away
    and pulls it along (`_swap_partner`). `keys` (n, 5): the learned order's key of each agent's actions, or
    (0, 5) for the distance order. False if `root` found no cell (then it stays, on a cell someone else
    claimed)."""
    cand, tie, stack, next_k, picked = scratch.candidates, scratch.tie, scratch.stack, scratch.next_k, scratch.next_cell
    learned = keys.shape[0] > 0
    top = 0
    stack[0] = root
    fresh = True  # the agent on top was just pushed: sort its candidates first
    child = -1  # -1: no child returned; 0: the child failed; 1: the child found a cell
    while top >= 0:
        agent = stack[top]
        here = np.int64(here_of[agent])
        count = world.num_targets[here]
        if fresh:  # own cell and free neighbours, one draw each, sorted on (distance or learned key, draw)
            for j in range(count):  # (learned: keys[agent] is sorted along, in place; read once per generation)
                cell = world.targets[here, j]
                key_d = keys[agent, j] if learned else float(world.dist[agent, cell])
                key_t = random_u64(rng)
                k = j
                while k > 0:
                    prev = cand[agent, k - 1]
                    prev_d = keys[agent, k - 1] if learned else float(world.dist[agent, prev])
                    if prev_d < key_d or (prev_d == key_d and tie[k - 1] < key_t):
                        break
                    cand[agent, k] = prev
                    if learned:
                        keys[agent, k] = prev_d
                    tie[k] = tie[k - 1]
                    k -= 1
                cand[agent, k] = cell
                if learned:
                    keys[agent, k] = key_d
                tie[k] = key_t
            next_k[agent] = 0
            fresh = False
            scratch.partner[agent] = NOBODY
            if params.swap:
                partner = _swap_partner(world, here_of, scratch, stamp, agent)
                scratch.partner[agent] = partner
                if partner != NOBODY:  # back away: the candidates from the worst up
                    for j in range(count // 2):
                        cand[agent, j], cand[agent, count - 1 - j] = cand[agent, count - 1 - j], cand[agent, j]
        if child == 1:  # the occupant it displaced found a cell: so has this agent
            if next_k[agent] == 0:
                _pull(here_of, scratch, stamp, params.rotations, agent)
            top -= 1
            continue
        if child == 0:  # the occupant could not move: try the next candidate
            next_k[agent] += 1
            child = -1
        pushed = False
        done = False
        while next_k[agent] < count:
            cell = cand[agent, next_k[agent]]
            if _claimed_by(scratch, cell, stamp) != NOBODY:  # vertex conflict
                next_k[agent] += 1
                continue
            other = _occupant(scratch, cell, stamp)
            if other != NOBODY and picked[other] == here:  # swap conflict
                next_k[agent] += 1
                continue
            if not params.rotations and other != agent and _closes_cycle(here_of, scratch, stamp, agent, other):
                next_k[agent] += 1
                continue
            _claim(scratch, cell, agent, stamp)
            if other != NOBODY and other != agent and picked[other] == UNSET:  # priority inheritance
                top += 1
                stack[top] = other
                fresh = True
                pushed = True
                break
            done = True
            break
        if pushed:
            continue
        if done:
            child = 1
            if next_k[agent] == 0:
                _pull(here_of, scratch, stamp, params.rotations, agent)
        else:  # no cell: it stays
            _claim(scratch, here, agent, stamp)
            child = 0
        top -= 1
    return child == 1


@njit(cache=True)
def _generate(world, tree, scratch, order, rng, node, constraint, params):
    """The configuration PIBT reaches from `node` under `constraint`, in scratch.next_cell; False if none.
    `order`: the `LearnedOrder` (empty weights: the distance order)."""
    counts = tree.counts
    counts[STAMP] += 1
    stamp = counts[STAMP]
    here_of = tree.config[node]
    n = here_of.shape[0]
    picked = scratch.next_cell
    for i in range(n):
        if here_of[i] == GONE:
            picked[i] = GONE
        else:
            picked[i] = UNSET
            scratch.now[here_of[i]] = i
            scratch.now_stamp[here_of[i]] = stamp
    keys = order.keys
    if order.weights.shape[0] > 0:  # the learned order scores every agent's moves in this configuration
        _learned_keys(world, order, here_of)
    c = constraint
    while tree.c_depth[c] > 0:  # the constrained agents' cells, no two the same
        cell = tree.c_cell[c]
        if _claimed_by(scratch, cell, stamp) != NOBODY:
            return False
        _claim(scratch, cell, tree.c_agent[c], stamp)
        c = tree.c_parent[c]
    c = constraint
    while tree.c_depth[c] > 0:  # and no two of them swapping (or, without rotations, in a cycle)
        agent = tree.c_agent[c]
        other = _occupant(scratch, tree.c_cell[c], stamp)
        if other != NOBODY and other != agent:
            if picked[other] == here_of[agent]:
                return False
            if not params.rotations and _closes_cycle(here_of, scratch, stamp, agent, other):
                return False
        c = tree.c_parent[c]
    for q in range(counts[ORDER_SIZE]):
        agent = scratch.order[q]
        if picked[agent] == UNSET and not _pibt(world, here_of, scratch, keys, stamp, rng, params, agent):
            return False
    if params.finish:
        for i in range(n):
            if picked[i] == world.goals[i]:
                picked[i] = GONE
    return True


# --- the search ---------------------------------------------------------------------------------


@njit(cache=True)
def _rewire(world, tree, start):
    """LaCAM*: spread a cheaper cost from `start` through the neighbour lists (FIFO, each node queued once at a
    time); the nodes that got cheaper and can still beat the best solution go on top of the stack."""
    capacity = tree.relax.shape[0]
    head, size = 0, 1
    tree.relax[0] = start
    tree.in_queue[start] = True
    num_changed = 0
    while size > 0:
        u = tree.relax[head]
        head = (head + 1) % capacity
        size -= 1
        tree.in_queue[u] = False
        e = tree.first_edge[u]
        while e != NO_LINK:
            v = tree.e_to[e]
            g = tree.cost[u] + _edge_cost(world, tree.config[u], tree.config[v])
            if g < tree.cost[v]:
                tree.cost[v] = g
                tree.parent[v] = u
                if not tree.in_queue[v]:
                    tree.relax[(head + size) % capacity] = v
                    size += 1
                    tree.in_queue[v] = True
                if not tree.improved[v]:
                    tree.improved[v] = True
                    tree.changed[num_changed] = v
                    num_changed += 1
            e = tree.e_next[e]
    goal = tree.counts[GOAL]
    for k in range(num_changed):
        v = tree.changed[k]
        tree.improved[v] = False
        if goal != NO_NODE and tree.cost[v] + tree.heuristic[v] < tree.cost[goal]:
            _push(tree, v)


@njit(cache=True)
def _iterate(world, tree, scratch, order, rng, params):
    """One iteration of the search (module docstring); returns RUNNING or why the search stops."""
    counts = tree.counts
    size = counts[OPEN_SIZE]
    if size == 0:
        return EXHAUSTED
    counts[ITERATIONS] += 1
    goal = counts[GOAL]
    if goal != NO_NODE and random_unit(rng) < RANDOM_TOP:  # LaCAM*: now and then a random node goes on top
        k = random_below(rng, size)
        tree.open[k], tree.open[size - 1] = tree.open[size - 1], tree.open[k]
    node = tree.open[size - 1]
    if goal != NO_NODE and tree.cost[node] + tree.heuristic[node] >= tree.cost[goal]:
        counts[OPEN_SIZE] = size - 1  # LaCAM*: cannot beat the solution
        return RUNNING
    if goal == NO_NODE and tree.heuristic[node] == 0:
        counts[GOAL] = node
        counts[FIRST_COST] = tree.cost[node]
        return RUNNING if params.anytime else FOUND
    c = tree.queue_head[node]
    if c == NO_LINK:
        counts[OPEN_SIZE] = size - 1
        return RUNNING
    tree.queue_head[node] = tree.c_next[c]
    _load_order(world, tree, scratch, node)
    depth = tree.c_depth[c]
    if depth < counts[ORDER_SIZE]:  # one more level of the constraint tree, at the back of the queue
        agent = scratch.order[depth]
        here = np.int64(tree.config[node, agent])
        count = world.num_targets[here]
        for j in range(count):
            scratch.cells[j] = world.targets[here, j]
        shuffle(scratch.cells, count, rng)
        for j in range(count):
            child = _new_constraint(tree, c, agent, scratch.cells[j], depth + 1)
            if tree.queue_head[node] == NO_LINK:
                tree.queue_head[node] = child
            else:
                tree.c_next[tree.queue_tail[node]] = child
            tree.queue_tail[node] = child
    if not _generate(world, tree, scratch, order, rng, node, c, params):
        return RUNNING
    cells = scratch.next_cell
    key = _hash(cells)
    known = _find(tree, key, cells)
    if known != NO_NODE:
        if params.anytime:
            _connect(tree, node, known)
            if not params.finish:
                _connect(tree, known, node)
            _rewire(world, tree, node)
            if random_unit(rng) < RANDOM_RESTART:  # LaCAM*: now and then back to the root instead
                known = 0
        _push(tree, known)
        return RUNNING
    if counts[NODES] >= params.node_limit:
        return NODE_LIMIT
    _push(tree, _add_node(world, tree, cells, key, node, params.anytime, not params.finish))
    return RUNNING


@njit(cache=True)
def _search(world, tree, scratch, order, rng, params, iterations):
    """Up to `iterations` iterations; returns RUNNING, NEED_ROOM (nothing done in the last one) or a stop."""
    for _ in range(iterations):
        if _shortage(tree) != 0:
            return NEED_ROOM
        status = _iterate(world, tree, scratch, order, rng, params)
        if status != RUNNING:
            return status
    return RUNNING


def _grown(array: np.ndarray, size: int, fill: Any = 0) -> np.ndarray:
    out = np.full((size,) + array.shape[1:], fill, dtype=array.dtype)
    out[: array.shape[0]] = array
    return out


def _grow(tree: SearchTree) -> SearchTree:
    """`tree` with the arrays `_shortage` names doubled (the hash table refilled)."""
    short = int(_shortage(tree))
    counts = tree.counts
    fields: dict[str, np.ndarray] = {}
    if short & 1:
        h = 2 * tree.parent.shape[0]
        for name in SearchTree._fields[:13]:
            fields[name] = _grown(getattr(tree, name), h, False if name in ("in_queue", "improved") else 0)
    if short & 2:
        c = 2 * tree.c_parent.shape[0]
        for name in ("c_parent", "c_agent", "c_cell", "c_depth", "c_next"):
            fields[name] = _grown(getattr(tree, name), c)
    if short & 4:
        fields["e_to"], fields["e_next"] = (
            _grown(tree.e_to, 2 * tree.e_to.shape[0]),
            _grown(tree.e_next, 2 * tree.e_to.shape[0]),
        )
    if short & 8:
        fields["open"] = _grown(tree.open, 2 * (int(counts[OPEN_SIZE]) + int(counts[NODES]) + 2))
    grown = tree._replace(**fields)
    if short & 16:
        grown = grown._replace(table=np.full(2 * tree.table.shape[0], EMPTY_SLOT, dtype=np.int64))
        _refill_table(grown)
    return grown


# --- the Python edge --------------------------------------------------------------------------------

STATUS_NAMES = {FOUND: "solved", NODE_LIMIT: "node_limit", EXHAUSTED: "exhausted"}


@dataclass(frozen=True)
class LaCAMResult:
    """What one search found: the plan (the root's configuration first) and how the search went.

    `status`: "solved" (LaCAM: the first solution), "optimal" (LaCAM*: the stack emptied after a solution, so
    its cost is the least there is), "no_solution" (the stack emptied first: the instance has none),
    "unreachable" (an agent's goal lies in another component), "node_limit" or "time_budget" (stopped; with
    `solved` the best solution so far). Without a solution the plan leads to the configuration nearest the
    goal (least sum of distances) the search saw.
    """

    cells: np.ndarray  # (T + 1, n) int64, flat cell of each agent at each step of the plan, GONE off the grid
    cols: int
    goals: np.ndarray  # (n, 2) int64
    solved: bool
    status: str
    nodes: int  # high-level nodes (configurations) created
    iterations: int  # search iterations (each takes one constraint and calls the generator once)
    cost: int  # sum of loss of the plan
    first_cost: int  # LaCAM*: sum of loss of the first solution found (-1 without one)
    seconds: float

    @property
    def length(self) -> int:
        """Steps of the plan (its makespan when solved)."""
        return int(self.cells.shape[0]) - 1

    @property
    def active(self) -> np.ndarray:
        """(T + 1, n) bool: the agent is on the grid."""
        return self.cells != GONE

    @property
    def positions(self) -> np.ndarray:
        """(T + 1, n, 2) int64 (row, col) of each agent; an agent off the grid is shown on its goal, as the env does."""
        cells = np.where(self.cells == GONE, self.goals[:, 0] * self.cols + self.goals[:, 1], self.cells)
        return np.stack([cells // self.cols, cells % self.cols], axis=-1)


def config_cells(
    free: np.ndarray, goals: np.ndarray, positions: np.ndarray, active: np.ndarray, finish: bool
) -> np.ndarray:
    """(n,) int64 flat cells of the agents on the grid, GONE for the others (and, with `finish`, for those on their goal)."""
    cols = free.shape[1]
    cells = (positions[:, 0] * cols + positions[:, 1]).astype(np.int64)
    gone = ~np.asarray(active, dtype=bool)
    if finish:
        gone |= np.all(positions == goals, axis=1)
    return np.where(gone, GONE, cells)


def check_budget(node_limit: object, time_budget: object) -> tuple[int, float | None]:
    """`node_limit` (an int >= 1) and `time_budget` (seconds > 0 or None), or a `PolicyError`."""
    if isinstance(node_limit, (bool, np.bool_)) or not isinstance(node_limit, (int, np.integer)) or node_limit < 1:
        raise PolicyError(f"node_limit must be an integer >= 1, got {node_limit!r}")
    if time_budget is not None:
        if isinstance(time_budget, bool) or not isinstance(time_budget, (int, float)) or not time_budget > 0:
            raise PolicyError(f"time_budget must be a number of seconds > 0 or None, got {time_budget!r}")
        time_budget = float(time_budget)
    return int(node_limit), time_budget


def lacam_search(
    free: np.ndarray,
    goals: np.ndarray,
    positions: np.ndarray,
    active: np.ndarray | None = None,
    *,
    finish: bool = False,
    rng: np.ndarray | int = 0,
    node_limit: int = 100_000,
    time_budget: float | None = None,
    anytime: bool = False,
    rotations: bool = True,
    swap: bool = True,
    priority: np.ndarray | None = None,
    dist: np.ndarray | None = None,
    extra_nodes: int | None = None,
    weights: np.ndarray | None = None,
) -> LaCAMResult:
    """Plan every agent on the grid from `positions` ((n, 2)) to `goals` on map `free` with LaCAM (LaCAM* with
    `anytime`: go on improving the sum of loss until the budget ends or the cost is optimal).

    `active` (n,) marks the agents on the grid (default all); with `finish` an agent leaves the grid when it
    steps onto its goal (on_target="finish"). `rng`: a seed or a (1,) uint64 `envs.random` generator,
    advanced in place. `rotations=False` plans without rotations (cycles of three or more agents each moving
    into the next one's cell), which the sequential collision rules never execute. `swap=False` leaves out
    PIBT's swap technique (plain LaCAM's generator). Stops at `node_limit` configurations or after `time_budget` seconds. `priority` (n,)
    non-negative ints: the agents' priorities at the root (default 0: the order of the distances to the goals;
    an agent that replans mid-episode passes how long each agent has been away from its goal, so that PIBT's
    order goes on where it was). `dist` is `goal_distances(free, goals)` when the caller has it. `extra_nodes`
    (LaCAM*): stop once that many more configurations were made after the first solution (status
    "node_limit"; checked every 256 iterations, so the same on every machine). `weights`: a linear policy's
    (`policies.linear_policy`, e.g. `load_linear(policies.shipped.LINEAR_CLASSIC_CHECKPOINT)`): PIBT tries each
    agent's moves in the order of the policy's scores in the node's configuration instead of by distance
    (the learned order; the draws break ties as before). Weights that score progress alone give the
    distance order, draw for draw.
    """
    began = time.perf_counter()
    node_limit, time_budget = check_budget(node_limit, time_budget)
    if extra_nodes is not None and (
        isinstance(extra_nodes, (bool, np.bool_)) or not isinstance(extra_nodes, (int, np.integer)) or extra_nodes < 1
    ):
        raise PolicyError(f"extra_nodes must be an integer >= 1 or None, got {extra_nodes!r}")
    free, goals = checked_map_and_goals(free, goals)
    positions = checked_cells(positions, "positions")
    n = len(goals)
    active = np.ones(n, dtype=bool) if active is None else np.asarray(active)
    if positions.shape != (n, 2) or active.shape != (n,) or active.dtype != np.bool_:
        raise PolicyError(
            f"positions {positions.shape} and active ({active.dtype} {active.shape}) do not fit {n} goals"
        )
    i = first_off_map(free, positions)
    if i >= 0:
        raise PolicyError(f"agent {i}'s position {tuple(positions[i].tolist())} is not a free cell of the map")
    generator = new_rng(check_seed(rng)) if isinstance(rng, (int, np.integer)) else rng
    if dist is None:
        dist = goal_distances(free, goals)
    cells = config_cells(free, goals, positions, active, finish)
    rows, cols = free.shape
    on_grid = cells != GONE
    if len(np.unique(cells[on_grid])) < int(on_grid.sum()):
        raise PolicyError("two agents on the grid share a cell")
    flat = dist.reshape(n, rows * cols)
    reach = flat[np.flatnonzero(on_grid), cells[on_grid]] if on_grid.any() else np.zeros(0, dtype=np.int64)
    if (reach >= UNREACHABLE).any():
        return LaCAMResult(
            cells[None].copy(), cols, goals, False, "unreachable", 0, 0, 0, -1, time.perf_counter() - began
        )
    world = make_world(free, goals, dist, cells)
    tree = make_tree(n, nodes=min(node_limit, 256))
    scratch = make_scratch(n, rows * cols)
    root_priority = np.zeros(n, dtype=np.int32) if priority is None else np.asarray(priority).astype(np.int32)
    if root_priority.shape != (n,) or (root_priority < 0).any():
        raise PolicyError(f"priority must be {n} non-negative integers")
    start_search(world, tree, cells.astype(np.int32), root_priority)
    params = SearchParams(bool(finish), bool(anytime), bool(rotations), bool(swap), node_limit)
    order = make_order(free, goals, dist, None if weights is None else checked_weights(weights))
    # compiles (or loads) the search before the clock runs
    status = int(_search(world, tree, scratch, order, generator, params, 0))
    clock = time.perf_counter()
    first_nodes = None  # LaCAM* with extra_nodes: the node count when the first solution was seen
    while status in (RUNNING, NEED_ROOM):
        if status == NEED_ROOM:
            tree = _grow(tree)
        elif time_budget is not None and time.perf_counter() - clock > time_budget:
            break
        status = int(_search(world, tree, scratch, order, generator, params, CHUNK))
        if extra_nodes is not None and status == RUNNING and tree.counts[GOAL] != NO_NODE:
            first_nodes = int(tree.counts[NODES]) if first_nodes is None else first_nodes
            if tree.counts[NODES] - first_nodes >= extra_nodes:
                status = NODE_LIMIT
    counts = tree.counts
    goal = int(counts[GOAL])
    solved = goal != NO_NODE
    if status in STATUS_NAMES:
        name = STATUS_NAMES[status]
    else:
        name = "time_budget"
    if name == "exhausted":
        name = "optimal" if solved else "no_solution"
    end = goal if solved else int(counts[BEST])
    path = [end]
    while tree.parent[path[-1]] != NO_NODE:
        path.append(int(tree.parent[path[-1]]))
    plan = tree.config[path[::-1]].astype(np.int64)
    return LaCAMResult(
        cells=plan,
        cols=cols,
        goals=goals,
        solved=solved,
        status=name,
        nodes=int(counts[NODES]),
        iterations=int(counts[ITERATIONS]),
        cost=int(tree.cost[end]),
        first_cost=int(counts[FIRST_COST]),
        seconds=time.perf_counter() - began,
    )


# --- the agent ----------------------------------------------------------------------------------


class LaCAMPolicy(AgentInterface):
    """LaCAM as an agent: plans once at the first decision of an episode, then plays the plan step by step.

    The plan is played as `policies.plan_execution.PlanExecution` does it: in lockstep under the soft rule;
    under the sequential rules (planned there without rotations, which they never move) each agent takes
    its next step once the agents the plan puts on its next cell before it have passed, so a follower that
    the rule held back catches up without a new plan. Only when the env shows a state the plan cannot
    explain (another snapshot, an unexpected move) does it plan again, from that state, with the priorities
    carried on (how long each agent has been away from its goal). If a search ends without a solution
    (budget), the agent plays the path to the best configuration it found and then PIBT
    (`policies.PIBTPolicy`, same seed) for the rest of the episode, without searching again.

    `last_plan_info` describes the last search (status, solved, nodes, iterations, seconds, cost, length, the
    step it planned at, and `fallback`: None, or "pibt" once the agent plays PIBT); `plans` counts the
    searches of this episode. `node_limit` bounds each search (and `time_budget` seconds, if given: a wall
    clock, so a search it stops depends on the machine and its load); `anytime`
    runs LaCAM* (the search goes on improving the plan's sum of loss until the budget ends); `swap=False`
    leaves PIBT's swap technique out of the generator. `anytime_work` (LaCAM*): after the first solution,
    search on for `anytime_work / n` more configurations (n agents on the grid; a budget of about the same
    work at every team size, the same plan on every machine). `refine` > 0 shortens a solved plan with that many
    iterations of LNS (`policies.lns.refine_plan`, `neighbourhood` agents each, at most `refine_work` A*
    expansions and `refine_time` seconds), within the steps left in the episode; under the sequential rules
    without following. `order`: how PIBT orders each agent's moves inside the search, "distance" (LaCAM's
    own), "learned" (the shipped linear-classic-v1's scores) or the path of a linear-rollout checkpoint
    (`lacam_search`'s `weights`).
    """

    def __init__(
        self,
        seed: int = 0,
        settings: EnvSettings | None = None,
        time_budget: float | None = None,
        node_limit: int = 100_000,
        anytime: bool = False,
        swap: bool = True,
        refine: int = 0,
        refine_time: float | None = None,
        neighbourhood: int = 8,
        anytime_work: int | None = None,
        refine_work: int | None = None,
        order: str = "distance",
    ):
        self.seed = check_seed(seed)
        self.node_limit, self.time_budget = check_budget(node_limit, time_budget)
        if anytime_work is not None:
            check_budget(anytime_work, None)
        self.anytime_work = anytime_work
        self.anytime = bool(anytime)
        self.swap = bool(swap)
        check_refine_budget(refine, refine_time, neighbourhood, refine_work)
        self.refine, self.refine_time, self.neighbourhood = int(refine), refine_time, int(neighbourhood)
        self.refine_work = None if refine_work is None else int(refine_work)
        self.order = order
        self._weights = order_weights(order)
        self._input = AgentInput(settings)
        self._tracker = EpisodeTracker()
        self._pibt = PIBTPolicy(seed=seed, settings=self._input.settings)
        self.reset()

    def reset(self) -> None:
        self._tracker.clear()
        self._input.reset()
        self._pibt.reset()
        self._rng = new_rng(self.seed)
        self._execution: PlanExecution | None = None
        self._decided = -1  # the env step of the last decision
        self._fallback = False
        self._last_on_goal = np.zeros(0, dtype=np.int64)  # (n,) last step each agent stood on its goal
        self.plans = 0
        self.last_plan_info: dict[str, Any] = {}

    def act(self, source: Any) -> np.ndarray:
        world, state = self._input.read(source)
        if self._tracker.observe(world, state.step) == Continuity.NEW_EPISODE:
            self._start_episode(world)
        on_goal = np.all(state.positions == world.goals, axis=1)
        self._last_on_goal[on_goal] = state.step
        self._last_on_goal = np.minimum(self._last_on_goal, state.step)  # a restored earlier snapshot
        if self._fallback:
            return self._pibt.act(source)
        cells = config_cells(world.free, world.goals, state.positions, state.active, world.on_target == FINISH)
        execution = self._execution
        if execution is not None and state.step == self._decided + 1:
            follows = execution.observe(cells)
        else:  # the same step again, or any other: the plan holds if the agents stand where their clocks say
            follows = execution is not None and execution.matches(cells)
        if execution is None or not follows:
            execution = self._replan(world, state)
        self._decided = state.step
        if execution.done:
            if self.last_plan_info["solved"]:
                return np.zeros(world.num_agents, dtype=np.int64)
            self._fallback = True
            self.last_plan_info["fallback"] = "pibt"
            return self._pibt.act(source)
        return execution.decide()

    def plan_ahead(self) -> np.ndarray | None:
        """The plan from the configuration now on ((T + 1, n) flat cells, row 0 now), while a solved plan is being
        played in lockstep (the soft rule) right after `act`; None otherwise (no plan, PIBT fallback, the
        sequential rules' per-agent clocks)."""
        execution = self._execution
        if execution is None or self._fallback or not execution.lockstep or not self.last_plan_info.get("solved"):
            return None
        clock = np.unique(execution.clock)
        return execution.plan[int(clock[0]) :] if len(clock) == 1 else None

    def adopt_plan(self, cells: np.ndarray) -> np.ndarray:
        """Play `cells` ((T + 1, n) flat cells, row 0 the configuration of the last `act`) instead of the plan
        being played, in its place (the next `act` follows it); its first joint action."""
        execution = self._execution
        if execution is None or self.plan_ahead() is None:
            raise PolicyError("adopt_plan needs a solved plan played in lockstep (call act first, soft rule)")
        cells = np.ascontiguousarray(cells, dtype=np.int64)
        if not np.array_equal(cells[0], execution.plan[execution.clock[0]]):
            raise PolicyError("the plan to adopt must start at the configuration now")
        self._execution = PlanExecution(cells, execution.goals, execution.cols, SOFT)
        self.last_plan_info["adopted"] = self.last_plan_info.get("adopted", 0) + 1
        return self._execution.decide()

    def _start_episode(self, world: Any) -> None:
        self._rng = new_rng(self.seed)
        self._pibt.reset()
        self._execution = None
        self._decided = -1
        self._fallback = False
        self.plans = 0
        self.last_plan_info = {}
        self._dist = goal_distances(world.free, world.goals)
        self._last_on_goal = np.zeros(world.num_agents, dtype=np.int64)

    def _replan(self, world: Any, state: Any) -> PlanExecution:
        on_grid = state.active.sum()
        result = lacam_search(
            world.free,
            world.goals,
            state.positions,
            state.active,
            finish=world.on_target == FINISH,
            rng=self._rng,
            node_limit=self.node_limit,
            time_budget=self.time_budget,
            anytime=self.anytime,
            rotations=world.collision == SOFT,
            swap=self.swap,
            priority=state.step - self._last_on_goal,
            dist=self._dist,
            extra_nodes=None if self.anytime_work is None else max(1, self.anytime_work // max(int(on_grid), 1)),
            weights=self._weights,
        )
        self.plans += 1
        self.last_plan_info = {
            "status": result.status,
            "solved": result.solved,
            "nodes": result.nodes,
            "iterations": result.iterations,
            "seconds": result.seconds,
            "cost": result.cost,
            "length": result.length,
            "step": state.step,
            "fallback": None,
        }
        plan = result.cells
        if result.solved and self.refine > 0:
            refined = refine_plan(
                world.free,
                world.goals,
                plan,
                finish=world.on_target == FINISH,
                no_follow=world.collision != SOFT,
                horizon=world.max_episode_steps - state.step,
                rng=self._rng,
                iterations=self.refine,
                time_budget=self.refine_time,
                work_limit=self.refine_work,
                size=self.neighbourhood,
                dist=self._dist,
            )
            plan = refined.cells
            self.last_plan_info["refined"] = {
                "cost_before": refined.cost_before,
                "cost": refined.cost,
                "iterations": refined.iterations,
                "accepted": refined.accepted,
                "seconds": refined.seconds,
                "expansions": refined.expansions,
            }
            self.last_plan_info["length"] = len(plan) - 1
        cols = world.free.shape[1]
        goals = (world.goals[:, 0] * cols + world.goals[:, 1]).astype(np.int64)
        self._execution = PlanExecution(plan, goals, cols, world.collision)
        return self._execution


def order_weights(order: object) -> np.ndarray | None:
    """The weights of a `LaCAMPolicy` `order`: None for "distance", the shipped linear-classic-v1 for "learned",
    else those of the linear-rollout checkpoint at that path (a one-line PolicyError if it is none)."""
    if order == "distance":
        return None
    if not isinstance(order, str) or not order:
        raise PolicyError(f"order must be 'distance', 'learned' or a linear-rollout checkpoint path, got {order!r}")
    from policies.shipped import LINEAR_CLASSIC_CHECKPOINT, shipped_linear

    return load_linear(LINEAR_CLASSIC_CHECKPOINT if order == "learned" else shipped_linear(order))


REFINE_WORK = 400_000_000  # lacam_lns's LNS work budget: about 60 s at the 3-10 M expansions/s measured here


class LaCAMLNSPolicy(LaCAMPolicy):
    """LaCAM* whose solved plan is shortened by LNS before it is played (`lacam_lns`): LaCAM* goes on for
    200,000 / n configurations after its first solution, then 5000 LNS iterations of 8 agents, none begun after
    `REFINE_WORK` A* expansions (`policies.lns`; about a minute here; no clock, so the same plan on every
    machine and under any load). Our strongest planner for classic MAPF's sum of costs: docs/benchmark.md. Any
    `LaCAMPolicy` option overrides these defaults."""

    DEFAULTS: dict[str, Any] = {"anytime": True, "anytime_work": 200_000, "refine": 5000, "refine_work": REFINE_WORK}

    def __init__(self, seed: int = 0, settings: EnvSettings | None = None, **options: Any):
        super().__init__(seed, settings, **{**self.DEFAULTS, **options})
