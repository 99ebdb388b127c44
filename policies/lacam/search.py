"""LaCAM's high-level search (`policies.lacam`; lacam3's `planner`): one iteration (`_iterate`), LaCAM*'s
rewiring (`_rewire`), the compiled driver (`_search`, a chunk of iterations), growing the tree between two
chunks (`_shortage`, `_grow`), and the Python edge: `lacam_search` and its `LaCAMResult`."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from envs.grid_tables import UNREACHABLE, goal_distances
from envs.random import new_rng, random_below, random_unit, shuffle
from envs.state import first_off_map
from policies.base import PolicyError, check_seed, checked_cells, checked_map_and_goals
from policies.lacam.generator import _generate
from policies.lacam.nodes import _add_node, _connect, _edge_cost, _load_order, _new_constraint, _push, start_search
from policies.lacam.state import (
    BEST,
    CHUNK,
    CONSTRAINTS,
    EDGES,
    EMPTY_SLOT,
    EXHAUSTED,
    FIRST_COST,
    FOUND,
    GOAL,
    GONE,
    ITERATIONS,
    NEED_ROOM,
    NO_LINK,
    NO_NODE,
    NODE_LIMIT,
    NODES,
    OPEN_SIZE,
    ORDER_SIZE,
    RANDOM_RESTART,
    RANDOM_TOP,
    RUNNING,
    SearchParams,
    SearchTree,
    make_order,
    make_scratch,
    make_tree,
    make_world,
)
from policies.lacam.table import _find, _hash, _refill_table
from policies.linear_policy import checked_weights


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
