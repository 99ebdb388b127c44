"""`PIBTPolicy`: one step of PIBT per env step (Okumura et al., "Priority Inheritance with Backtracking
for Iterative Multi-agent Path Finding", IJCAI 2019 / AIJ 2022).

Each step the active agents, from the highest priority down, pick their next cell; an agent that has
not picked yet does so when asked by a higher-priority one.

- Priority of agent i at step t: (t - the last step it stood on its goal, 0 if never) + a tie-break
  in [0, 1) drawn once per episode. With `on_target="finish"` every active agent has waited equally
  long, so the order is a fixed random one; with `"nothing"` an agent on its goal drops to the
  bottom and is pushed aside by everyone still travelling.
- Candidates: its own cell and the free neighbours, sorted by BFS distance to its goal ignoring
  agents (`policies.distances.goal_distances`); equal distances are ordered by one fresh 64-bit draw
  per candidate from the policy's seeded generator (a random tie-break, redrawn every step).
- Vertex assignment: the agent takes the first candidate nobody has claimed for the next step and
  whose current occupant does not plan to move into the agent's own cell (no swaps). If that occupant
  has not picked yet it inherits the priority and picks now (priority inheritance); if it cannot move
  anywhere the agent tries its next candidate (backtracking). An agent with no valid candidate stays.

The proposed joint move has no vertex and no swap conflict among the active agents. Agents that have
finished (inactive under `on_target="finish"`) are off the grid and block no one. PIBT proposes
following moves (into a cell vacated in the same step) and rotations: `collision="soft"` executes them
all; under `"priority"` and `"random_priority"` a follower moves only if its leader was ordered first
(random order: half the time), and a rotation does not move at all; the others then wait a step.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numba import njit

from envs.random import new_rng, py_random_u64, random_u64, random_unit
from envs.rules import MOVES, NUM_ACTIONS
from policies.base import Continuity, EpisodeTracker, check_seed, read_env
from policies.distances import goal_distances

NOBODY = -1  # no agent in a cell / no next cell picked yet


class PIBTScratch(NamedTuple):
    """Preallocated arrays of one PIBT step; `occupied_*` are all NOBODY between calls."""

    occupied_now: np.ndarray  # (rows * cols,) int64, active agent in each cell now, or NOBODY
    occupied_next: np.ndarray  # (rows * cols,) int64, agent that claimed each cell for the next step
    next_cell: np.ndarray  # (n,) int64, the cell each agent picked (row * cols + col), or NOBODY
    candidates: np.ndarray  # (n, 5) int64, an agent's candidate cells, best first
    tie: np.ndarray  # (5,) uint64, random tie-break keys of the candidates being sorted


def make_pibt_scratch(rows: int, cols: int, num_agents: int) -> PIBTScratch:
    """Fresh PIBT arrays for `num_agents` agents on a rows x cols grid."""
    cells = rows * cols
    return PIBTScratch(occupied_now=np.full(cells, NOBODY, dtype=np.int64),
                       occupied_next=np.full(cells, NOBODY, dtype=np.int64),
                       next_cell=np.full(num_agents, NOBODY, dtype=np.int64),
                       candidates=np.zeros((num_agents, NUM_ACTIONS), dtype=np.int64),
                       tie=np.zeros(NUM_ACTIONS, dtype=np.uint64))


@njit(cache=True)
def _sort_candidates(free, dist, positions, agent, rng, scratch):
    """Write the agent's candidate cells, best first, into scratch.candidates[agent]; return how many."""
    rows, cols = free.shape
    r0, c0 = positions[agent, 0], positions[agent, 1]
    cand, tie = scratch.candidates[agent], scratch.tie
    count = 0
    for a in range(NUM_ACTIONS):  # wait first, then up, down, left, right: the order of the draws
        r, c = r0 + MOVES[a, 0], c0 + MOVES[a, 1]
        if not (0 <= r < rows and 0 <= c < cols) or not free[r, c]:
            continue
        key_d = dist[agent, r, c]
        key_t = random_u64(rng)
        cell = r * cols + c
        k = count  # insertion sort on (distance, tie-break)
        while k > 0:
            pr, pc = cand[k - 1] // cols, cand[k - 1] % cols
            if dist[agent, pr, pc] < key_d or (dist[agent, pr, pc] == key_d and tie[k - 1] < key_t):
                break
            cand[k] = cand[k - 1]
            tie[k] = tie[k - 1]
            k -= 1
        cand[k] = cell
        tie[k] = key_t
        count += 1
    return count


@njit(cache=True)
def _pick(free, dist, positions, agent, rng, scratch):
    """PIBT's vertex assignment for `agent` (recursive through priority inheritance); True if it moved freely."""
    cols = free.shape[1]
    here = positions[agent, 0] * cols + positions[agent, 1]
    now, nxt, picked = scratch.occupied_now, scratch.occupied_next, scratch.next_cell
    count = _sort_candidates(free, dist, positions, agent, rng, scratch)
    for k in range(count):
        cell = scratch.candidates[agent, k]
        if nxt[cell] != NOBODY:
            continue  # vertex conflict: claimed already
        other = now[cell]
        if other != NOBODY and picked[other] == here:
            continue  # swap conflict: the occupant moves into our cell
        picked[agent] = cell
        nxt[cell] = agent
        if other != NOBODY and other != agent and picked[other] == NOBODY:
            if not _pick(free, dist, positions, other, rng, scratch):
                continue  # the occupant cannot leave (it now stays and holds the cell): backtrack
        return True
    picked[agent] = here
    nxt[here] = agent
    return False


@njit(cache=True)
def pibt_step(free, dist, positions, active, order, rng, scratch, next_positions, out):
    """One PIBT step: fill `next_positions` (n, 2) and the joint action `out` (n,) int64.

    `order` lists the active agents from the highest priority down; inactive agents wait and keep
    their position. `dist` is (n, rows, cols) BFS distances to each goal.
    """
    rows, cols = free.shape
    n = positions.shape[0]
    now, nxt, picked = scratch.occupied_now, scratch.occupied_next, scratch.next_cell
    for i in range(n):
        picked[i] = NOBODY
        if active[i]:
            now[positions[i, 0] * cols + positions[i, 1]] = i
    for k in range(order.shape[0]):
        i = order[k]
        if picked[i] == NOBODY:
            _pick(free, dist, positions, i, rng, scratch)
    for i in range(n):
        out[i] = 0
        next_positions[i, 0] = positions[i, 0]
        next_positions[i, 1] = positions[i, 1]
        if not active[i]:
            continue
        now[positions[i, 0] * cols + positions[i, 1]] = NOBODY
        nxt[picked[i]] = NOBODY
        r, c = picked[i] // cols, picked[i] % cols
        next_positions[i, 0] = r
        next_positions[i, 1] = c
        for a in range(1, NUM_ACTIONS):
            if positions[i, 0] + MOVES[a, 0] == r and positions[i, 1] + MOVES[a, 1] == c:
                out[i] = a


def reference_pibt_step(free: np.ndarray, dist: np.ndarray, positions: np.ndarray, active: np.ndarray,
                        order: np.ndarray, rng: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Plain-Python twin of `pibt_step` over tuples and dicts; returns (next_positions, actions)."""
    rows, cols = free.shape
    here = [tuple(p) for p in positions.tolist()]
    occupied_now = {here[i]: i for i in range(len(here)) if active[i]}
    occupied_next: dict[tuple[int, int], int] = {}
    picked: dict[int, tuple[int, int]] = {}

    def candidates(i: int) -> list[tuple[int, int]]:
        keyed = []
        for dr, dc in MOVES.tolist():
            cell = (here[i][0] + dr, here[i][1] + dc)
            if 0 <= cell[0] < rows and 0 <= cell[1] < cols and free[cell]:
                keyed.append((int(dist[i][cell]), py_random_u64(rng), cell))
        return [cell for _, _, cell in sorted(keyed)]

    def pick(i: int) -> bool:
        for cell in candidates(i):
            if cell in occupied_next:
                continue
            other = occupied_now.get(cell)
            if other is not None and picked.get(other) == here[i]:
                continue
            picked[i] = cell
            occupied_next[cell] = i
            if other is not None and other != i and other not in picked and not pick(other):
                continue
            return True
        picked[i] = here[i]
        occupied_next[here[i]] = i
        return False

    for i in order.tolist():
        if i not in picked:
            pick(i)
    moves = [tuple(m) for m in MOVES.tolist()]
    next_positions = np.array(positions, dtype=np.int64, copy=True)
    actions = np.zeros(len(here), dtype=np.int64)
    for i, cell in picked.items():
        next_positions[i] = cell
        actions[i] = moves.index((cell[0] - here[i][0], cell[1] - here[i][1]))
    return next_positions, actions


def priority_order(priorities: np.ndarray, active: np.ndarray) -> np.ndarray:
    """Active agents from the highest priority down (ties, which the tie-breaks make unlikely, by index)."""
    agents = np.flatnonzero(active)
    return agents[np.argsort(-priorities[agents], kind="stable")].astype(np.int64)


class PIBTPolicy:
    """PIBT as a per-step policy: priority inheritance and backtracking over the active agents.

    See the module docstring for priorities, tie-breaking and how the env executes the proposals.
    """

    def __init__(self, seed: int = 0):
        self.seed = check_seed(seed)
        self._tracker = EpisodeTracker()
        self._scratch: PIBTScratch | None = None
        self._dist: np.ndarray | None = None  # (n, rows, cols) BFS distances of the current scenario
        self.reset()

    def reset(self) -> None:
        self._tracker.clear()  # the next act() starts a new episode
        self._rng = new_rng(self.seed)
        self._last_on_goal: np.ndarray | None = None  # (n,) int64, last step each agent stood on its goal
        self._tie: np.ndarray | None = None  # (n,) float64 in [0, 1), drawn per episode

    def act(self, env: Any) -> np.ndarray:
        world, state = read_env(env)
        if self._tracker.observe(world, state.step) == Continuity.NEW_EPISODE:
            self._start_episode(world)
        n = world.num_agents
        on_goal = np.all(state.positions == world.goals, axis=1)
        self._last_on_goal[on_goal] = state.step
        self._last_on_goal = np.minimum(self._last_on_goal, state.step)  # a restored earlier snapshot
        priorities = (state.step - self._last_on_goal) + self._tie
        order = priority_order(priorities, state.active)
        out = np.zeros(n, dtype=np.int64)
        next_positions = np.empty((n, 2), dtype=np.int64)
        pibt_step(world.free, self._dist, state.positions, state.active, order, self._rng, self._scratch,
                  next_positions, out)
        return out

    def _start_episode(self, world) -> None:
        self._rng = new_rng(self.seed)
        n = world.num_agents
        rows, cols = world.free.shape
        self._dist = goal_distances(world.free, world.goals)
        if self._scratch is None or self._scratch.next_cell.shape[0] != n or \
                self._scratch.occupied_now.shape[0] != rows * cols:
            self._scratch = make_pibt_scratch(rows, cols, n)
        self._last_on_goal = np.zeros(n, dtype=np.int64)
        self._tie = np.array([random_unit(self._rng) for _ in range(n)], dtype=np.float64)
