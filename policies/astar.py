"""`AStarPolicy`: the paper's modified A* baseline (Pitanov et al. 2023, "Algorithms" paragraph).

Each step, for each active agent, A* plans on the full map with the other active agents' cells as
obstacles and the agent takes the plan's first action. If no such path exists (another agent blocks
the goal or walls it in) the agent follows the shortest path ignoring agents instead (its first move
may then bump into an agent; the env makes that a wait).

The paper's modification, "if the last two actions of the algorithm do not lead to the target, the
agent chooses a random action instead", is read as: keep each agent's BFS distance to its goal
(ignoring agents) over the episode; at step t >= 2, if that distance now is not smaller than two steps
ago (d_t >= d_{t-2}), the agent takes a uniformly random action (one of all five, from the policy's
seeded generator) instead of the A* action. An agent standing on its goal (possible with
`on_target="nothing"`) always waits. The history needs consecutive steps: when the policy is asked
about a state that does not follow the last one, the rule waits two steps before it applies again.

The search: A* over the 4-connected grid with the BFS distance ignoring agents as heuristic (exact
without agents, consistent, and never more than the true cost with them), a binary min-heap on one
int64 key per entry, (f, h, cell) in lexicographic order: lowest f first, then the deeper node (lower
h), then the lower cell index, so ties break the same way in the compiled kernel and in the
plain-Python reference; neighbours are relaxed in action order (up, down, left, right) and a node's
parent changes only on a strict improvement.
"""

from __future__ import annotations

import heapq
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from envs.grid_tables import UNREACHABLE, goal_distances
from envs.random import new_rng, py_random_below, random_below
from envs.rules import MOVES, NUM_ACTIONS
from envs.settings import EnvSettings
from policies.base import Continuity, EpisodeTracker, PolicyError, check_seed
from policies.interface import AgentInput, AgentInterface

NO_PATH = -1  # path length returned when A* finds no path
NO_PARENT = -1  # parent of the start cell


class AStarScratch(NamedTuple):
    """Preallocated arrays of the search, reused by every call (one per thread)."""

    blocked: np.ndarray  # (rows, cols) bool, cells of the other active agents; all False between calls
    g: np.ndarray  # (rows * cols,) int64, best known cost from the start
    parent: np.ndarray  # (rows * cols,) int64, predecessor cell on the best known path
    seen: np.ndarray  # (rows * cols,) int64, stamp of the search that last touched the cell
    stamp: np.ndarray  # (1,) int64, the current search's stamp (grows by one per search)
    heap: np.ndarray  # (4 * rows * cols + 1,) int64, keys (f * (cells + 1) + h) * cells + cell


def make_astar_scratch(rows: int, cols: int) -> AStarScratch:
    """Fresh search arrays for a rows x cols grid."""
    cells = rows * cols
    if (2 * cells + 1) * (cells + 1) * cells >= np.iinfo(np.int64).max:
        raise PolicyError(f"a {rows}x{cols} grid is too large for the A* heap keys (at most about 1.6 million cells)")
    return AStarScratch(
        blocked=np.zeros((rows, cols), dtype=np.bool_),
        g=np.zeros(cells, dtype=np.int64),
        parent=np.zeros(cells, dtype=np.int64),
        seen=np.zeros(cells, dtype=np.int64),
        stamp=np.zeros(1, dtype=np.int64),
        heap=np.zeros(4 * cells + 1, dtype=np.int64),
    )


@njit(cache=True, inline="always")
def heap_push(heap, size, key):
    """Push `key` on the binary min-heap heap[:size]; the new size (the A* searches' open lists)."""
    k = size
    heap[k] = key
    while k > 0:
        up = (k - 1) >> 1
        if heap[up] <= heap[k]:
            break
        heap[up], heap[k] = heap[k], heap[up]
        k = up
    return size + 1


@njit(cache=True, inline="always")
def heap_pop(heap, size):
    """Pop the least key of the binary min-heap heap[:size]: (key, new size)."""
    top = heap[0]
    size -= 1
    heap[0] = heap[size]
    k = 0
    while True:
        left = 2 * k + 1
        if left >= size:
            break
        child = left
        if left + 1 < size and heap[left + 1] < heap[left]:
            child = left + 1
        if heap[k] <= heap[child]:
            break
        heap[k], heap[child] = heap[child], heap[k]
        k = child
    return top, size


@njit(cache=True)
def astar_search(free, blocked, use_blocked, h, start_r, start_c, scratch):
    """A* from (start_r, start_c) to the goal of the distance table `h` ((rows, cols), 0 at the goal).

    Cells marked in `blocked` are impassable when `use_blocked` (the start itself never is). Returns
    (first action, path length); (0, 0) at the goal and (0, NO_PATH) when no path exists.
    """
    rows, cols = free.shape
    cells = rows * cols
    if h[start_r, start_c] == 0:
        return 0, 0
    if h[start_r, start_c] >= UNREACHABLE:
        return 0, NO_PATH
    g, parent, seen, heap = scratch.g, scratch.parent, scratch.seen, scratch.heap
    scratch.stamp[0] += 1
    stamp = scratch.stamp[0]
    big = cells + 1
    start = start_r * cols + start_c
    seen[start] = stamp
    g[start] = 0
    parent[start] = NO_PARENT
    size = heap_push(heap, 0, (h[start_r, start_c] * big + h[start_r, start_c]) * cells + start)
    goal = -1
    while size > 0:
        key, size = heap_pop(heap, size)
        cell = key % cells
        r, c = cell // cols, cell % cols
        if key // cells // big != g[cell] + h[r, c]:
            continue  # a stale entry: the cell was reached more cheaply since
        if h[r, c] == 0:
            goal = cell
            break
        ng = g[cell] + 1
        for a in range(1, NUM_ACTIONS):
            nr, nc = r + MOVES[a, 0], c + MOVES[a, 1]
            if not (0 <= nr < rows and 0 <= nc < cols) or not free[nr, nc] or h[nr, nc] >= UNREACHABLE:
                continue
            if use_blocked and blocked[nr, nc]:
                continue
            nxt = nr * cols + nc
            if seen[nxt] != stamp or ng < g[nxt]:
                seen[nxt] = stamp
                g[nxt] = ng
                parent[nxt] = cell
                f = ng + h[nr, nc]
                size = heap_push(heap, size, (f * big + h[nr, nc]) * cells + nxt)
    if goal < 0:
        return 0, NO_PATH
    step = goal
    while parent[step] != start:
        step = parent[step]
    dr, dc = step // cols - start_r, step % cols - start_c
    for a in range(1, NUM_ACTIONS):
        if MOVES[a, 0] == dr and MOVES[a, 1] == dc:
            return a, g[goal]
    return 0, g[goal]  # unreachable: the first step is always a neighbour


@njit(cache=True)
def astar_actions(free, dist, positions, active, stuck, rng, scratch, out):
    """Fill `out` (n,) int64 with the modified-A* joint action.

    Inactive agents wait; a `stuck` agent draws a uniform action in 0..4 from `rng` (in index
    order); every other agent takes the first action of A* with the other active agents as
    obstacles, or of A* ignoring agents when that finds no path. `dist` is (n, rows, cols).
    """
    n = positions.shape[0]
    blocked = scratch.blocked
    for i in range(n):
        if active[i]:
            blocked[positions[i, 0], positions[i, 1]] = True
    for i in range(n):
        out[i] = 0
        if not active[i]:
            continue
        if stuck[i]:
            out[i] = random_below(rng, NUM_ACTIONS)
            continue
        r, c = positions[i, 0], positions[i, 1]
        blocked[r, c] = False
        # A* with the other agents as obstacles, then ignoring them: one call site with a runtime flag, so one
        # compiled signature (the literals True and False at two call sites compiled astar_search twice)
        action = 0
        for attempt in range(2):
            action, length = astar_search(free, blocked, attempt == 0, dist[i], r, c, scratch)
            if length != NO_PATH:
                break
        blocked[r, c] = True
        out[i] = action
    for i in range(n):
        if active[i]:
            blocked[positions[i, 0], positions[i, 1]] = False


def reference_astar(
    free: np.ndarray, blocked: set[tuple[int, int]], h: np.ndarray, start: tuple[int, int]
) -> tuple[int, int]:
    """Plain-Python twin of `astar_search` (heapq on (f, h, cell) tuples, dicts for costs and parents)."""
    rows, cols = free.shape
    sr, sc = start
    if h[sr, sc] == 0:
        return 0, 0
    if h[sr, sc] >= UNREACHABLE:
        return 0, NO_PATH
    g = {start: 0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    todo = [(int(h[sr, sc]), int(h[sr, sc]), sr * cols + sc)]
    while todo:
        f, _, index = heapq.heappop(todo)
        cell = divmod(index, cols)
        if f != g[cell] + h[cell]:
            continue
        if h[cell] == 0:
            step = cell
            while parent[step] != start:
                step = parent[step]
            move = (step[0] - sr, step[1] - sc)
            return [tuple(m) for m in MOVES.tolist()].index(move), g[cell]
        for dr, dc in MOVES[1:].tolist():
            nxt = (cell[0] + dr, cell[1] + dc)
            if not (0 <= nxt[0] < rows and 0 <= nxt[1] < cols) or not free[nxt] or h[nxt] >= UNREACHABLE:
                continue
            if nxt in blocked:
                continue
            if nxt not in g or g[cell] + 1 < g[nxt]:
                g[nxt] = g[cell] + 1
                parent[nxt] = cell
                heapq.heappush(todo, (g[nxt] + int(h[nxt]), int(h[nxt]), nxt[0] * cols + nxt[1]))
    return 0, NO_PATH


def reference_astar_actions(
    free: np.ndarray, dist: np.ndarray, positions: np.ndarray, active: np.ndarray, stuck: np.ndarray, rng: list[int]
) -> np.ndarray:
    """Plain-Python twin of `astar_actions` (`rng` is a one-element list, see `envs.random`)."""
    cells = [tuple(p) for p in positions.tolist()]
    out = np.zeros(len(cells), dtype=np.int64)
    for i, cell in enumerate(cells):
        if not active[i]:
            continue
        if stuck[i]:
            out[i] = py_random_below(rng, NUM_ACTIONS)
            continue
        others = {cells[j] for j in range(len(cells)) if active[j] and j != i}
        action, length = reference_astar(free, others, dist[i], cell)
        if length == NO_PATH:
            action, length = reference_astar(free, set(), dist[i], cell)
        out[i] = action
    return out


def stuck_agents(active: np.ndarray, distance_now: np.ndarray, distance_two_ago: np.ndarray | None) -> np.ndarray:
    """(n,) bool: the paper's random-action rule, active agents off their goal with d_t >= d_{t-2}."""
    if distance_two_ago is None:
        return np.zeros(len(active), dtype=bool)
    return active & (distance_now > 0) & (distance_now >= distance_two_ago)


class AStarPolicy(AgentInterface):
    """The paper's modified A* baseline: replan around the other agents each step, random when stuck.

    See the module docstring for the exact reading of the paper's rule.
    """

    def __init__(self, seed: int = 0, settings: EnvSettings | None = None):
        self.seed = check_seed(seed)
        self._input = AgentInput(settings)
        self._tracker = EpisodeTracker()
        self._scratch: AStarScratch | None = None
        self._dist = np.zeros((0, 0, 0), dtype=np.int64)  # (n, rows, cols) BFS distances of the current scenario
        self.reset()

    def reset(self) -> None:
        self._tracker.clear()  # the next act() starts a new episode
        self._input.reset()
        self._rng = new_rng(self.seed)
        self._history: list[np.ndarray] = []  # (n,) BFS distances at consecutive steps, newest last (at most 3)

    def act(self, source: Any) -> np.ndarray:
        world, state = self._input.read(source)
        seen = self._tracker.observe(world, state.step)
        if seen == Continuity.NEW_EPISODE:
            self._rng = new_rng(self.seed)
            self._history = []
            self._dist = goal_distances(world.free, world.goals)
            rows, cols = world.free.shape
            if self._scratch is None or self._scratch.blocked.shape != (rows, cols):
                self._scratch = make_astar_scratch(rows, cols)
        elif seen == Continuity.JUMP:
            self._history = []
        n = world.num_agents
        distance_now = self._dist[np.arange(n), state.positions[:, 0], state.positions[:, 1]]
        if seen == Continuity.SAME_STEP and self._history:
            self._history[-1] = distance_now  # asked again (maybe about another snapshot of this step)
        else:
            self._history = (self._history + [distance_now])[-3:]
        two_ago = self._history[-3] if len(self._history) == 3 else None
        stuck = stuck_agents(state.active, distance_now, two_ago)
        out = np.zeros(n, dtype=np.int64)
        astar_actions(world.free, self._dist, state.positions, state.active, stuck, self._rng, self._scratch, out)
        return out
