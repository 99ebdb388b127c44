"""The plain-Python twin of `policies.lacam.lacam_search`: the same LaCAM (LaCAM* with `anytime`) over tuples,
dicts and deques, slow and meant to be read; the oracle of tests/test_lacam.py, which checks that both give
the same plan, node count and iteration count from the same seed.

Each step is written as the module docstring of `policies.lacam` describes it. The random draws come in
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
from policies.lacam import RANDOM_RESTART, RANDOM_TOP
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
    rows, cols = free.shape
    goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    positions = np.asarray(positions, dtype=np.int64).reshape(-1, 2)
    n = len(goals)
    on_grid = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool).copy()
    goal = [int(r) * cols + int(c) for r, c in goals]
    start = [int(r) * cols + int(c) for r, c in positions]
    if finish:
        on_grid &= np.array([start[i] != goal[i] for i in range(n)], dtype=bool)
    root: Config = tuple(start[i] if on_grid[i] else GONE for i in range(n))
    table = reference_distance_tables(free, goals)
    dist = [{r * cols + c: int(table[i, r, c]) for r in range(rows) for c in range(cols)} for i in range(n)]
    rng = [int(new_rng(seed)[0])]
    if any(cell != GONE and dist[i][cell] >= UNREACHABLE for i, cell in enumerate(root)):
        return ReferenceResult(np.array([root], dtype=np.int64), False, "unreachable", 0, 0, 0, rng[0])
    root_priority = [0] * n if priority is None else [int(p) for p in priority]

    def unit() -> float:
        """envs.random.random_unit"""
        return (py_random_u64(rng) >> 11) * (1.0 / 9007199254740992.0)

    def targets(cell: int) -> list[int]:
        """Own cell first, then the free neighbours up, down, left, right."""
        r, c = divmod(cell, cols)
        out = [cell]
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            if 0 <= r + dr < rows and 0 <= c + dc < cols and free[r + dr, c + dc]:
                out.append((r + dr) * cols + c + dc)
        return out

    start_dist = [dist[i][root[i]] if root[i] != GONE else 0 for i in range(n)]
    rank = {agent: k for k, agent in enumerate(sorted(range(n), key=lambda i: (-start_dist[i], i)))}

    def heuristic(config: Config) -> int:
        return sum(dist[i][cell] for i, cell in enumerate(config) if cell != GONE)

    def edge_cost(a: Config, b: Config) -> int:
        return sum(1 for i in range(n) if a[i] != GONE and (a[i] != goal[i] or b[i] != goal[i]))

    nodes: list[_Node] = []
    explored: dict[Config, int] = {}
    best = [0]

    def add_node(config: Config, parent: int | None) -> int:
        at_goal = [cell == GONE or dist[i][cell] == 0 for i, cell in enumerate(config)]
        if parent is None:
            priority, cost = list(root_priority), 0
        else:
            priority = [0 if at_goal[i] else nodes[parent].priority[i] + 1 for i in range(n)]
            cost = nodes[parent].cost + edge_cost(nodes[parent].config, config)
        nodes.append(_Node(config, priority, parent, cost, heuristic(config)))
        k = len(nodes) - 1
        explored[config] = k
        if nodes[k].heuristic < nodes[best[0]].heuristic:
            best[0] = k
        if anytime and parent is not None:
            connect(parent, k)
            if not finish:
                connect(k, parent)
        return k

    def connect(a: int, b: int) -> None:
        if b not in nodes[a].neighbours:
            nodes[a].neighbours.insert(0, b)

    def order_of(node: _Node) -> list[int]:
        agents = [i for i in range(n) if node.config[i] != GONE]
        return sorted(agents, key=lambda i: (-node.priority[i], rank[i]))

    def generate(node: _Node, constraint: Constraint, order: list[int]) -> Config | None:
        here = node.config
        occupant = {cell: i for i, cell in enumerate(here) if cell != GONE}
        picked: dict[int, int] = {}
        claimed: dict[int, int] = {}
        for agent, cell in constraint:
            if cell in claimed:
                return None
            picked[agent] = cell
            claimed[cell] = agent

        def closes_cycle(agent: int, other: int | None) -> bool:
            """agent moving into other's cell, other into a third's, ..., the last into agent's cell?"""
            while other is not None and other != agent:
                if other not in picked or picked[other] == here[other]:
                    return False
                other = occupant.get(picked[other])
            return other == agent

        for agent, cell in constraint:
            other = occupant.get(cell)
            if other is not None and other != agent:
                if picked.get(other) == here[agent] or (not rotations and closes_cycle(agent, other)):
                    return None

        stands = np.array([c != GONE for c in here])  # the configuration as the linear policy's features read it
        where = np.array([divmod(max(c, 0), cols) for c in here], dtype=np.int64).reshape(n, 2)

        def order_key(i: int, cell: int) -> float:
            """Distance to the goal, or (learned order) minus the linear policy's score of the move."""
            if weights is None:
                return float(dist[i][cell])
            (r, c), (to_r, to_c) = divmod(here[i], cols), divmod(cell, cols)
            a = [tuple(int(v) for v in m) for m in MOVES].index((to_r - r, to_c - c))
            features = reference_features(free, table, where, goals, stands, i)[a]
            return -sum(float(w) * float(f) for w, f in zip(weights, features, strict=True))

        def candidates(i: int) -> list[int]:
            keyed = [(order_key(i, cell), py_random_u64(rng), cell) for cell in targets(here[i])]
            return [cell for _, _, cell in sorted(keyed)]

        def open_ways(cell: int, came_from: int) -> tuple[int, int | None]:
            """Neighbours of `cell` but `came_from` and dead ends held by an agent on its goal; the last of them."""
            count, last = 0, None
            for u in targets(cell)[1:]:
                j = occupant.get(u)
                if u == came_from or (len(targets(u)) == 2 and j is not None and goal[j] == u):
                    continue
                count, last = count + 1, u
            return count, last

        def swap_required(pusher: int, puller: int, pusher_cell: int, puller_cell: int) -> bool:
            for _ in range(rows * cols):
                if dist[pusher][puller_cell] >= dist[pusher][pusher_cell]:
                    break
                count, ahead = open_ways(puller_cell, pusher_cell)
                if count >= 2:
                    return False
                if count <= 0 or ahead is None:
                    break
                pusher_cell, puller_cell = puller_cell, ahead
            return dist[puller][pusher_cell] < dist[puller][puller_cell] and (
                dist[pusher][pusher_cell] == 0 or dist[pusher][puller_cell] < dist[pusher][pusher_cell]
            )

        def swap_possible(pusher_cell: int, puller_cell: int) -> bool:
            origin = pusher_cell
            for _ in range(rows * cols):
                if puller_cell == origin:
                    return False
                count, ahead = open_ways(puller_cell, pusher_cell)
                if count >= 2:
                    return True
                if count <= 0 or ahead is None:
                    return False
                pusher_cell, puller_cell = puller_cell, ahead
            return False

        def swap_partner(i: int, best: int) -> int | None:
            """Who agent i must swap with: the undecided occupant of its best cell, facing it in a corridor, or a
            neighbour that needs to get past it."""
            other = occupant.get(best)
            if other is not None and other != i and other not in picked:
                if swap_required(i, other, here[i], best) and swap_possible(best, here[i]):
                    return other
            if best != here[i]:
                for u in targets(here[i])[1:]:
                    other = occupant.get(u)
                    if other is not None and u != best:
                        if swap_required(other, i, here[i], best) and swap_possible(best, here[i]):
                            return other
            return None

        def pull(i: int, partner: int | None) -> None:
            """i took its first cell: its swap partner, if undecided, follows it into its cell."""
            if partner is None or partner in picked or here[i] in claimed:
                return
            if not rotations and closes_cycle(partner, i):
                return
            picked[partner] = here[i]
            claimed[here[i]] = partner

        def pick(i: int) -> bool:
            cells = candidates(i)
            partner = swap_partner(i, cells[0]) if swap else None
            if partner is not None:
                cells.reverse()  # back away, pulling the partner along
            for k, cell in enumerate(cells):
                if cell in claimed:
                    continue
                other = occupant.get(cell)
                if other is not None and picked.get(other) == here[i]:
                    continue
                if not rotations and other is not None and other != i and closes_cycle(i, other):
                    continue
                picked[i] = cell
                claimed[cell] = i
                if other is not None and other != i and other not in picked and not pick(other):
                    continue
                if k == 0:
                    pull(i, partner)
                return True
            picked[i] = here[i]
            claimed[here[i]] = i
            return False

        for agent in order:
            if agent not in picked and not pick(agent):
                return None
        out = [picked.get(i, GONE) for i in range(n)]
        if finish:
            out = [GONE if out[i] == goal[i] else out[i] for i in range(n)]
        return tuple(out)

    def rewire(start_node: int, goal_node: int | None) -> None:
        queue, waiting, changed = deque([start_node]), {start_node}, []
        while queue:
            u = queue.popleft()
            waiting.discard(u)
            for v in nodes[u].neighbours:
                g = nodes[u].cost + edge_cost(nodes[u].config, nodes[v].config)
                if g < nodes[v].cost:
                    nodes[v].cost, nodes[v].parent = g, u
                    if v not in waiting:
                        queue.append(v)
                        waiting.add(v)
                    if v not in changed:
                        changed.append(v)
        for v in changed:
            if goal_node is not None and nodes[v].cost + nodes[v].heuristic < nodes[goal_node].cost:
                stack.append(v)

    stack = [add_node(root, None)]
    found: int | None = None
    iterations = 0
    status = ""
    while True:
        if not stack:
            status = "optimal" if found is not None else "no_solution"
            break
        iterations += 1
        if found is not None and unit() < RANDOM_TOP:
            j = py_random_below(rng, len(stack))
            stack[j], stack[-1] = stack[-1], stack[j]
        k = stack[-1]
        node = nodes[k]
        if found is not None and node.cost + node.heuristic >= nodes[found].cost:
            stack.pop()
            continue
        if found is None and node.heuristic == 0:
            found = k
            if not anytime:
                status = "solved"
                break
            continue
        if not node.queue:
            stack.pop()
            continue
        constraint = node.queue.popleft()
        order = order_of(node)
        if len(constraint) < len(order):
            agent = order[len(constraint)]
            cells = targets(node.config[agent])
            for j in range(len(cells) - 1, 0, -1):  # envs.random.shuffle
                s = py_random_below(rng, j + 1)
                cells[j], cells[s] = cells[s], cells[j]
            node.queue.extend(constraint + ((agent, cell),) for cell in cells)
        config = generate(node, constraint, order)
        if config is None:
            continue
        if config in explored:
            known = explored[config]
            if anytime:
                connect(k, known)
                if not finish:
                    connect(known, k)
                rewire(k, found)
                if unit() < RANDOM_RESTART:
                    known = 0
            stack.append(known)
            continue
        if len(nodes) >= node_limit:
            status = "node_limit"
            break
        stack.append(add_node(config, k))
    end = found if found is not None else best[0]
    path = [end]
    while nodes[path[-1]].parent is not None:
        path.append(nodes[path[-1]].parent)  # type: ignore[arg-type]
    plan = np.array([nodes[p].config for p in reversed(path)], dtype=np.int64)
    return ReferenceResult(plan, found is not None, status, len(nodes), iterations, nodes[end].cost, rng[0])
