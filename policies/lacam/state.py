"""The arrays of one LaCAM search (`policies.lacam`): the sentinels, the counters' slots and status codes, the
static instance (`SearchWorld`), the switches (`SearchParams`), the growable tree (`SearchTree`), the
generator's working arrays (`SearchScratch`), the learned order's (`LearnedOrder`), and their makers."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from envs.rules import MOVES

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
