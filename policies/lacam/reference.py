"""The plain-Python twin of `policies.lacam.lacam_search`: the same LaCAM (LaCAM* with `anytime`) over tuples,
dicts and deques, slow and meant to be read; the oracle of tests/test_lacam.py, which checks that both give
the same plan, node count and iteration count from the same seed.

Each step is a module function that reads like the pseudocode of Okumura's papers, with its state passed
explicitly: `reference_lacam` (the high-level loop), `_low_level_expand` (one more level of a node's
constraint tree), `_get_next_config` (the configuration generator), `_pibt` (PIBT with the swap technique),
`_rewire` (LaCAM*'s cost spreading) and `_backtrack` (the plan from the root). The random draws come in
the same order as in the kernel (a new constraint level shuffles its cells, then the generator draws one
tie-break per candidate of every agent PIBT asks, in the order it asks them), so the two agree draw for draw.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from envs.grid_tables import UNREACHABLE, reference_distance_tables
from envs.random import new_rng, py_random_below, py_random_u64
from envs.rules import MOVES
from policies.lacam.state import RANDOM_RESTART, RANDOM_TOP
from policies.linear_policy import reference_features

GONE = -1

Config = tuple[int, ...]
Constraint = tuple[tuple[int, int], ...]  # (agent, cell) pairs, the first agent in the order first


@dataclass
class _Node:
    config: Config
    priority: list[int]
    parent: int | None
    cost: int
    heuristic: int
    queue: deque[Constraint] = field(default_factory=lambda: deque([()]))
    neighbours: list[int] = field(default_factory=list)  # LaCAM*: newest first


@dataclass(frozen=True)
class ReferenceResult:
    cells: np.ndarray  # (T + 1, n) int64, as LaCAMResult.cells
    solved: bool
    status: str
    nodes: int
    iterations: int
    cost: int
    rng: int  # the generator's state at the end (the kernel's, draw for draw)


@dataclass(frozen=True)
class _Instance:
    """What one search does not change: the map, the goals, their distances and the switches."""

    free: np.ndarray  # (rows, cols) bool
    goals: np.ndarray  # (n, 2) int64
    goal: list[int]  # each agent's goal as a flat cell
    table: np.ndarray  # (n, rows, cols) BFS distances (the linear policy's features read them)
    dist: list[dict[int, int]]  # the same per flat cell
    weights: np.ndarray | None  # the learned order's linear policy, None: the distance order
    finish: bool
    anytime: bool
    rotations: bool
    swap: bool

    @property
    def n(self) -> int:
        return len(self.goal)

    @property
    def cols(self) -> int:
        return int(self.free.shape[1])


@dataclass
class _Search:
    """The high-level search's state: the nodes, the explored configurations, the stack and the generator."""

    rank: dict[int, int]  # the root's tie order: farther from the goal first, then index
    root_priority: list[int]
    rng: list[int]  # the SplitMix64 state, advanced in place
    nodes: list[_Node] = field(default_factory=list)
    explored: dict[Config, int] = field(default_factory=dict)
    stack: list[int] = field(default_factory=list)
    best: int = 0  # the node of least heuristic
    found: int | None = None  # the first goal node


@dataclass
class _Generation:
    """One call of the configuration generator: the node's configuration and the picks so far."""

    here: Config
    occupant: dict[int, int]  # cell -> agent in `here`
    picked: dict[int, int] = field(default_factory=dict)  # agent -> its next cell
    claimed: dict[int, int] = field(default_factory=dict)  # next cell -> agent
    stands: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))  # on the grid (features)
    where: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))  # (row, col) (features)


# --- small pieces ---------------------------------------------------------------------------------------


def _unit(rng: list[int]) -> float:
    """envs.random.random_unit"""
    return (py_random_u64(rng) >> 11) * (1.0 / 9007199254740992.0)


def _targets(inst: _Instance, cell: int) -> list[int]:
    """Own cell first, then the free neighbours up, down, left, right."""
    rows, cols = inst.free.shape
    r, c = divmod(cell, cols)
    out = [cell]
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        if 0 <= r + dr < rows and 0 <= c + dc < cols and inst.free[r + dr, c + dc]:
            out.append((r + dr) * cols + c + dc)
    return out


def _heuristic(inst: _Instance, config: Config) -> int:
    return sum(inst.dist[i][cell] for i, cell in enumerate(config) if cell != GONE)


def _edge_cost(inst: _Instance, a: Config, b: Config) -> int:
    return sum(1 for i in range(inst.n) if a[i] != GONE and (a[i] != inst.goal[i] or b[i] != inst.goal[i]))


def _connect(search: _Search, a: int, b: int) -> None:
    if b not in search.nodes[a].neighbours:
        search.nodes[a].neighbours.insert(0, b)


def _add_node(inst: _Instance, search: _Search, config: Config, parent: int | None) -> int:
    """A new node for `config`, reached from `parent` (None: the root); its index."""
    nodes = search.nodes
    at_goal = [cell == GONE or inst.dist[i][cell] == 0 for i, cell in enumerate(config)]
    if parent is None:
        priority, cost = list(search.root_priority), 0
    else:
        priority = [0 if at_goal[i] else nodes[parent].priority[i] + 1 for i in range(inst.n)]
        cost = nodes[parent].cost + _edge_cost(inst, nodes[parent].config, config)
    nodes.append(_Node(config, priority, parent, cost, _heuristic(inst, config)))
    k = len(nodes) - 1
    search.explored[config] = k
    if nodes[k].heuristic < nodes[search.best].heuristic:
        search.best = k
    if inst.anytime and parent is not None:
        _connect(search, parent, k)
        if not inst.finish:
            _connect(search, k, parent)
    return k


def _order_of(inst: _Instance, search: _Search, node: _Node) -> list[int]:
    """The agents on the grid in `node`, highest priority first, ties by the root's rank."""
    agents = [i for i in range(inst.n) if node.config[i] != GONE]
    return sorted(agents, key=lambda i: (-node.priority[i], search.rank[i]))


# --- the low level ----------------------------------------------------------------------------------------


def _low_level_expand(inst: _Instance, search: _Search, node: _Node, constraint: Constraint, order: list[int]) -> None:
    """One more level of the node's constraint tree: the next agent in the order, each of its cells (shuffled)."""
    if len(constraint) >= len(order):
        return
    agent = order[len(constraint)]
    cells = _targets(inst, node.config[agent])
    for j in range(len(cells) - 1, 0, -1):  # envs.random.shuffle
        s = py_random_below(search.rng, j + 1)
        cells[j], cells[s] = cells[s], cells[j]
    node.queue.extend(constraint + ((agent, cell),) for cell in cells)


# --- the configuration generator --------------------------------------------------------------------------


def _closes_cycle(gen: _Generation, agent: int, other: int | None) -> bool:
    """agent moving into other's cell, other into a third's, ..., the last into agent's cell?"""
    while other is not None and other != agent:
        if other not in gen.picked or gen.picked[other] == gen.here[other]:
            return False
        other = gen.occupant.get(gen.picked[other])
    return other == agent


def _order_key(inst: _Instance, gen: _Generation, i: int, cell: int) -> float:
    """Distance to the goal, or (learned order) minus the linear policy's score of the move."""
    if inst.weights is None:
        return float(inst.dist[i][cell])
    cols = inst.cols
    (r, c), (to_r, to_c) = divmod(gen.here[i], cols), divmod(cell, cols)
    a = [tuple(int(v) for v in m) for m in MOVES].index((to_r - r, to_c - c))
    features = reference_features(inst.free, inst.table, gen.where, inst.goals, gen.stands, i)[a]
    return -sum(float(w) * float(f) for w, f in zip(inst.weights, features, strict=True))


def _candidates(inst: _Instance, gen: _Generation, rng: list[int], i: int) -> list[int]:
    """Agent i's next cells, best first: by order key, ties by one draw each."""
    keyed = [(_order_key(inst, gen, i, cell), py_random_u64(rng), cell) for cell in _targets(inst, gen.here[i])]
    return [cell for _, _, cell in sorted(keyed)]


def _open_ways(inst: _Instance, gen: _Generation, cell: int, came_from: int) -> tuple[int, int | None]:
    """Neighbours of `cell` but `came_from` and dead ends held by an agent on its goal; the last of them."""
    count, last = 0, None
    for u in _targets(inst, cell)[1:]:
        j = gen.occupant.get(u)
        if u == came_from or (len(_targets(inst, u)) == 2 and j is not None and inst.goal[j] == u):
            continue
        count, last = count + 1, u
    return count, last


def _swap_required(
    inst: _Instance, gen: _Generation, pusher: int, puller: int, pusher_cell: int, puller_cell: int
) -> bool:
    """Must `pusher` (towards its goal, through puller's cell) and `puller` (the other way) swap?"""
    dist = inst.dist
    for _ in range(inst.free.size):
        if dist[pusher][puller_cell] >= dist[pusher][pusher_cell]:
            break
        count, ahead = _open_ways(inst, gen, puller_cell, pusher_cell)
        if count >= 2:
            return False
        if count <= 0 or ahead is None:
            break
        pusher_cell, puller_cell = puller_cell, ahead
    return dist[puller][pusher_cell] < dist[puller][puller_cell] and (
        dist[pusher][pusher_cell] == 0 or dist[pusher][puller_cell] < dist[pusher][pusher_cell]
    )


def _swap_possible(inst: _Instance, gen: _Generation, pusher_cell: int, puller_cell: int) -> bool:
    """Is there a side way along the corridor from puller_cell away from pusher_cell, where the two can swap?"""
    origin = pusher_cell
    for _ in range(inst.free.size):
        if puller_cell == origin:
            return False
        count, ahead = _open_ways(inst, gen, puller_cell, pusher_cell)
        if count >= 2:
            return True
        if count <= 0 or ahead is None:
            return False
        pusher_cell, puller_cell = puller_cell, ahead
    return False


def _swap_partner(inst: _Instance, gen: _Generation, i: int, best: int) -> int | None:
    """Who agent i must swap with: the undecided occupant of its best cell, facing it in a corridor, or a
    neighbour that needs to get past it."""
    here = gen.here[i]
    other = gen.occupant.get(best)
    if other is not None and other != i and other not in gen.picked:
        if _swap_required(inst, gen, i, other, here, best) and _swap_possible(inst, gen, best, here):
            return other
    if best != here:
        for u in _targets(inst, here)[1:]:
            other = gen.occupant.get(u)
            if other is not None and u != best:
                if _swap_required(inst, gen, other, i, here, best) and _swap_possible(inst, gen, best, here):
                    return other
    return None


def _pull(inst: _Instance, gen: _Generation, i: int, partner: int | None) -> None:
    """i took its first cell: its swap partner, if undecided, follows it into its cell."""
    here = gen.here[i]
    if partner is None or partner in gen.picked or here in gen.claimed:
        return
    if not inst.rotations and _closes_cycle(gen, partner, i):
        return
    gen.picked[partner] = here
    gen.claimed[here] = partner


def _pibt(inst: _Instance, gen: _Generation, rng: list[int], i: int) -> bool:
    """PIBT(i): agent i takes its best cell no one claimed, pushing its occupant (priority inheritance) and
    backtracking to the next cell if the occupant finds none; False if i must stay on a claimed cell."""
    cells = _candidates(inst, gen, rng, i)
    partner = _swap_partner(inst, gen, i, cells[0]) if inst.swap else None
    if partner is not None:
        cells.reverse()  # back away, pulling the partner along
    here = gen.here[i]
    for k, cell in enumerate(cells):
        if cell in gen.claimed:
            continue
        other = gen.occupant.get(cell)
        if other is not None and gen.picked.get(other) == here:
            continue
        if not inst.rotations and other is not None and other != i and _closes_cycle(gen, i, other):
            continue
        gen.picked[i] = cell
        gen.claimed[cell] = i
        if other is not None and other != i and other not in gen.picked and not _pibt(inst, gen, rng, other):
            continue
        if k == 0:
            _pull(inst, gen, i, partner)
        return True
    gen.picked[i] = here
    gen.claimed[here] = i
    return False


def _get_next_config(
    inst: _Instance, search: _Search, node: _Node, constraint: Constraint, order: list[int]
) -> Config | None:
    """The configuration PIBT reaches from `node` under `constraint`, or None (conflicting constraints, or an
    agent found no cell)."""
    here = node.config
    gen = _Generation(here, {cell: i for i, cell in enumerate(here) if cell != GONE})
    for agent, cell in constraint:
        if cell in gen.claimed:
            return None
        gen.picked[agent] = cell
        gen.claimed[cell] = agent
    for agent, cell in constraint:
        other = gen.occupant.get(cell)
        if other is not None and other != agent:
            if gen.picked.get(other) == here[agent] or (not inst.rotations and _closes_cycle(gen, agent, other)):
                return None
    gen.stands = np.array([c != GONE for c in here])  # the configuration as the linear policy's features read it
    gen.where = np.array([divmod(max(c, 0), inst.cols) for c in here], dtype=np.int64).reshape(inst.n, 2)
    for agent in order:
        if agent not in gen.picked and not _pibt(inst, gen, search.rng, agent):
            return None
    out = [gen.picked.get(i, GONE) for i in range(inst.n)]
    if inst.finish:
        out = [GONE if out[i] == inst.goal[i] else out[i] for i in range(inst.n)]
    return tuple(out)


# --- the high level ---------------------------------------------------------------------------------------


def _rewire(inst: _Instance, search: _Search, start: int) -> None:
    """LaCAM*: spread a cheaper cost from `start` through the neighbours (FIFO); the nodes that got cheaper
    and can still beat the solution go on the stack."""
    nodes = search.nodes
    queue, waiting, changed = deque([start]), {start}, []
    while queue:
        u = queue.popleft()
        waiting.discard(u)
        for v in nodes[u].neighbours:
            g = nodes[u].cost + _edge_cost(inst, nodes[u].config, nodes[v].config)
            if g < nodes[v].cost:
                nodes[v].cost, nodes[v].parent = g, u
                if v not in waiting:
                    queue.append(v)
                    waiting.add(v)
                if v not in changed:
                    changed.append(v)
    found = search.found
    for v in changed:
        if found is not None and nodes[v].cost + nodes[v].heuristic < nodes[found].cost:
            search.stack.append(v)


def _backtrack(search: _Search, end: int) -> np.ndarray:
    """The configurations from the root to `end` along the parents, (T + 1, n) int64."""
    nodes = search.nodes
    path = [end]
    while nodes[path[-1]].parent is not None:
        path.append(nodes[path[-1]].parent)  # type: ignore[arg-type]
    return np.array([nodes[p].config for p in reversed(path)], dtype=np.int64)


def _instance(
    free: np.ndarray,
    goals: np.ndarray,
    weights: np.ndarray | None,
    switches: tuple[bool, bool, bool, bool],
) -> _Instance:
    """The `_Instance` of a map and its goals; `switches`: finish, anytime, rotations, swap."""
    rows, cols = free.shape
    table = reference_distance_tables(free, goals)
    dist = [{r * cols + c: int(table[i, r, c]) for r in range(rows) for c in range(cols)} for i in range(len(goals))]
    goal = [int(r) * cols + int(c) for r, c in goals]
    return _Instance(free, goals, goal, table, dist, weights, *switches)


def reference_lacam(
    free: np.ndarray,
    goals: np.ndarray,
    positions: np.ndarray,
    active: np.ndarray | None = None,
    *,
    finish: bool = False,
    seed: int = 0,
    node_limit: int = 100_000,
    anytime: bool = False,
    rotations: bool = True,
    swap: bool = True,
    priority: np.ndarray | None = None,
    weights: np.ndarray | None = None,
) -> ReferenceResult:
    """`lacam_search(free, goals, positions, active, finish=, rng=seed, node_limit=, anytime=, rotations=, swap=,
    priority=, weights=)` step by step."""
    free = np.asarray(free, dtype=bool)
    goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    positions = np.asarray(positions, dtype=np.int64).reshape(-1, 2)
    inst = _instance(free, goals, weights, (finish, anytime, rotations, swap))
    n, cols = inst.n, inst.cols
    on_grid = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool).copy()
    start = [int(r) * cols + int(c) for r, c in positions]
    if finish:
        on_grid &= np.array([start[i] != inst.goal[i] for i in range(n)], dtype=bool)
    root: Config = tuple(start[i] if on_grid[i] else GONE for i in range(n))
    rng = [int(new_rng(seed)[0])]
    if any(cell != GONE and inst.dist[i][cell] >= UNREACHABLE for i, cell in enumerate(root)):
        return ReferenceResult(np.array([root], dtype=np.int64), False, "unreachable", 0, 0, 0, rng[0])
    start_dist = [inst.dist[i][root[i]] if root[i] != GONE else 0 for i in range(n)]
    rank = {agent: k for k, agent in enumerate(sorted(range(n), key=lambda i: (-start_dist[i], i)))}
    root_priority = [0] * n if priority is None else [int(p) for p in priority]
    search = _Search(rank, root_priority, rng)
    search.stack.append(_add_node(inst, search, root, None))
    nodes, stack = search.nodes, search.stack
    iterations = 0
    status = ""
    while True:
        if not stack:
            status = "optimal" if search.found is not None else "no_solution"
            break
        iterations += 1
        if search.found is not None and _unit(rng) < RANDOM_TOP:
            j = py_random_below(rng, len(stack))
            stack[j], stack[-1] = stack[-1], stack[j]
        k = stack[-1]
        node = nodes[k]
        if search.found is not None and node.cost + node.heuristic >= nodes[search.found].cost:
            stack.pop()
            continue
        if search.found is None and node.heuristic == 0:
            search.found = k
            if not anytime:
                status = "solved"
                break
            continue
        if not node.queue:
            stack.pop()
            continue
        constraint = node.queue.popleft()
        order = _order_of(inst, search, node)
        _low_level_expand(inst, search, node, constraint, order)
        config = _get_next_config(inst, search, node, constraint, order)
        if config is None:
            continue
        if config in search.explored:
            known = search.explored[config]
            if anytime:
                _connect(search, k, known)
                if not finish:
                    _connect(search, known, k)
                _rewire(inst, search, k)
                if _unit(rng) < RANDOM_RESTART:
                    known = 0
            stack.append(known)
            continue
        if len(nodes) >= node_limit:
            status = "node_limit"
            break
        stack.append(_add_node(inst, search, config, k))
    end = search.found if search.found is not None else search.best
    return ReferenceResult(
        _backtrack(search, end), search.found is not None, status, len(nodes), iterations, nodes[end].cost, rng[0]
    )
