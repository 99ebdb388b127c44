"""`PIBTPolicy`: one step of PIBT per env step (Okumura et al., "Priority Inheritance with Backtracking
for Iterative Multi-agent Path Finding", IJCAI 2019 / AIJ 2022).

Each step the active agents, from the highest priority down, pick their next cell; an agent that has
not picked yet does so when asked by a higher-priority one.

- Priority of agent i at step t: (t - the last step it stood on its goal, 0 if never) + a tie-break
  in [0, 1) drawn once per episode. With `on_target="finish"` every active agent has waited equally
  long, so the order is a fixed random one; with `"nothing"` an agent on its goal drops to the
  bottom and is pushed aside by everyone still travelling.
- Candidates: its own cell and the free neighbours, sorted by BFS distance to its goal ignoring
  agents (`envs.grid_tables.goal_distances`); equal distances are ordered by one fresh 64-bit draw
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

The kernel `pibt_step` is shared with the search in `hybrid` (its "pibt" default policy). It runs the
recursion of priority inheritance on an explicit stack inside one function: a numba call that passes
arrays costs ~0.2 us in reference counting, which made the recursive version about three times slower.
It can also plan around agents whose actions are given (`fixed`, the ones the search tree has decided):
their target cells are claimed first. `reference_pibt_step` is its recursive plain-Python twin.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numba import njit

from envs.goal_tables import GoalDistanceCache, action_keys
from envs.grid_tables import goal_distances, move_table
from envs.random import new_rng, py_random_u64, random_u64, random_unit
from envs.rules import MOVES, NUM_ACTIONS
from envs.settings import EnvSettings
from policies.base import Continuity, EpisodeTracker, check_seed
from policies.interface import AgentInput, AgentInterface

NOBODY = -1  # no agent in a cell / no next cell picked yet
DISTANCE_ORDER = np.zeros((0, NUM_ACTIONS), dtype=np.float64)  # `pibt_step`'s keys for PIBT's own candidate order
_NO_TABLES = np.zeros((1, 1, 1), dtype=np.int64)  # `pibt_step`'s dist when keys are given (never read)


class PIBTScratch(NamedTuple):
    """Preallocated arrays of one PIBT step; `occupied_*` are all NOBODY between calls."""

    occupied_now: np.ndarray  # (rows * cols,) int64, active agent in each cell now, or NOBODY
    occupied_next: np.ndarray  # (rows * cols,) int64, agent that claimed each cell for the next step
    next_cell: np.ndarray  # (n,) int64, the cell each agent picked (row * cols + col), or NOBODY
    candidates: np.ndarray  # (n, 5) int64, an agent's candidate cells, best first
    tie: np.ndarray  # (5,) uint64, random tie-break keys of the candidates being sorted
    rank: np.ndarray  # (5,) float64, the sort keys (distance, or a given preference) of the candidates being sorted
    stack: np.ndarray  # (n,) int64, the agents whose pick is under way, the one asked first at the bottom
    next_k: np.ndarray  # (n,) int64, the index in `candidates` of the next cell each agent on the stack tries


def make_pibt_scratch(rows: int, cols: int, num_agents: int) -> PIBTScratch:
    """Fresh PIBT arrays for `num_agents` agents on a rows x cols grid."""
    cells = rows * cols
    return PIBTScratch(
        occupied_now=np.full(cells, NOBODY, dtype=np.int64),
        occupied_next=np.full(cells, NOBODY, dtype=np.int64),
        next_cell=np.full(num_agents, NOBODY, dtype=np.int64),
        candidates=np.zeros((num_agents, NUM_ACTIONS), dtype=np.int64),
        tie=np.zeros(NUM_ACTIONS, dtype=np.uint64),
        rank=np.zeros(NUM_ACTIONS, dtype=np.float64),
        stack=np.zeros(num_agents, dtype=np.int64),
        next_k=np.zeros(num_agents, dtype=np.int64),
    )


@njit(cache=True)
def pibt_step(free, dist, moves, num_moves, positions, active, order, fixed, rng, scratch, actions, keys):
    """One PIBT step for the active agents in priority `order` ((m,) agent indices, highest first): writes
    the joint action to `actions` (n,) int64, 0 for inactive agents.

    `keys` orders each agent's candidates: (0, 5) for PIBT's own order (BFS distance to the goal), or
    (n, 5) float64 with `keys[i, a]` the key of agent i's action a, smallest first (a learned preference:
    `policies.linear_policy.linear_keys`); equal keys are ordered by the random draws either way.

    `dist` is (n, rows, cols) BFS distances to each goal, `moves` / `num_moves` the grid's `envs.grid_tables.move_table`,
    `scratch` a `PIBTScratch`. Agents with `fixed[i]` (active, not in `order`) keep the action already in
    `actions[i]`: the cell it aims at (their own if that is off the grid or an obstacle) is claimed for
    them before anyone picks, so PIBT plans the others around them. With no agent fixed this is the
    plain PIBT step of the module docstring.
    """
    rows, cols = free.shape
    n = positions.shape[0]
    now, nxt, picked = scratch.occupied_now, scratch.occupied_next, scratch.next_cell
    cand_all, tie, rank, stack, next_k = scratch.candidates, scratch.tie, scratch.rank, scratch.stack, scratch.next_k
    given = keys.shape[0] > 0
    for i in range(n):
        picked[i] = NOBODY
        if active[i]:
            now[positions[i, 0] * cols + positions[i, 1]] = i
    for i in range(n):
        if active[i] and fixed[i]:
            r, c = positions[i, 0] + MOVES[actions[i], 0], positions[i, 1] + MOVES[actions[i], 1]
            if not (0 <= r < rows and 0 <= c < cols and free[r, c]):
                r, c = positions[i, 0], positions[i, 1]
            picked[i] = r * cols + c
            nxt[r * cols + c] = i
    for q in range(order.shape[0]):
        root = order[q]
        if picked[root] != NOBODY:
            continue
        # depth-first vertex assignment; frame = (agent on stack, next candidate index in next_k[agent])
        top = 0
        stack[0] = root
        fresh = True  # the agent on top was just pushed: sort its candidates first
        child_result = -1  # -1: no child returned; 0: child failed; 1: child succeeded
        while top >= 0:
            agent = stack[top]
            r0, c0 = positions[agent, 0], positions[agent, 1]
            here = r0 * cols + c0
            if fresh:  # candidates: own cell and free neighbours, one draw each, sorted on (key, draw)
                for j in range(num_moves[r0, c0]):
                    a = moves[r0, c0, j]
                    r, c = r0 + MOVES[a, 0], c0 + MOVES[a, 1]
                    key_d = keys[agent, a] if given else float(dist[agent, r, c])
                    key_t = random_u64(rng)
                    k = j  # insertion sort
                    while k > 0:
                        prev_d = rank[k - 1]
                        if prev_d < key_d or (prev_d == key_d and tie[k - 1] < key_t):
                            break
                        cand_all[agent, k] = cand_all[agent, k - 1]
                        tie[k] = tie[k - 1]
                        rank[k] = prev_d
                        k -= 1
                    cand_all[agent, k] = r * cols + c
                    tie[k] = key_t
                    rank[k] = key_d
                next_k[agent] = 0
                fresh = False
            if child_result == 1:  # the occupant it displaced could move: so does this agent
                top -= 1
                continue
            if child_result == 0:  # the occupant could not move: backtrack to the next candidate
                next_k[agent] += 1
                child_result = -1
            count = num_moves[r0, c0]
            pushed = False
            done = False
            while next_k[agent] < count:
                cell = cand_all[agent, next_k[agent]]
                if nxt[cell] != NOBODY:  # vertex conflict: claimed already
                    next_k[agent] += 1
                    continue
                other = now[cell]
                if other != NOBODY and picked[other] == here:  # swap conflict: the occupant moves into our cell
                    next_k[agent] += 1
                    continue
                picked[agent] = cell
                nxt[cell] = agent
                if other != NOBODY and other != agent and picked[other] == NOBODY:  # priority inheritance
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
                child_result = 1
            else:  # no valid candidate: it stays
                picked[agent] = here
                nxt[here] = agent
                child_result = 0
            top -= 1
    for i in range(n):
        if not active[i]:
            actions[i] = 0
            continue
        now[positions[i, 0] * cols + positions[i, 1]] = NOBODY
        nxt[picked[i]] = NOBODY
        if fixed[i]:
            continue
        dr = picked[i] // cols - positions[i, 0]
        dc = picked[i] % cols - positions[i, 1]
        actions[i] = 1 if dr == -1 else 2 if dr == 1 else 3 if dc == -1 else 4 if dc == 1 else 0


def reference_pibt_step(
    free: np.ndarray,
    dist: np.ndarray,
    positions: np.ndarray,
    active: np.ndarray,
    order: np.ndarray,
    rng: list[int],
    fixed: dict[int, int] | None = None,
    keys: np.ndarray | None = None,
) -> np.ndarray:
    """Plain-Python twin of `pibt_step` (recursive, over tuples and dicts); returns the joint action (n,).

    `fixed` maps the agents PIBT plans around to their actions (returned as given); `keys` (n, 5), if given,
    orders the candidates instead of the distance, as `pibt_step`'s.
    """
    fixed = {} if fixed is None else fixed
    rows, cols = free.shape
    steps = [tuple(m) for m in MOVES.tolist()]
    here = [tuple(p) for p in np.asarray(positions).tolist()]
    occupied_now = {here[i]: i for i in range(len(here)) if active[i]}
    occupied_next: dict[tuple[int, int], int] = {}
    picked: dict[int, tuple[int, int]] = {}

    def target(i: int, a: int) -> tuple[tuple[int, int], bool]:
        cell = (here[i][0] + steps[a][0], here[i][1] + steps[a][1])
        return cell, 0 <= cell[0] < rows and 0 <= cell[1] < cols and bool(free[cell])

    for i, a in fixed.items():
        if active[i]:
            cell, ok = target(i, a)
            picked[i] = cell if ok else here[i]
            occupied_next[picked[i]] = i

    def candidates(i: int) -> list[tuple[int, int]]:
        keyed = []
        for a in range(len(steps)):
            cell, ok = target(i, a)
            if ok:
                key = float(keys[i][a]) if keys is not None else float(dist[i][cell])
                keyed.append((key, py_random_u64(rng), cell))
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

    for i in np.asarray(order).tolist():
        if i not in picked:
            pick(i)
    actions = np.zeros(len(here), dtype=np.int64)
    for i, cell in picked.items():
        actions[i] = fixed[i] if i in fixed else steps.index((cell[0] - here[i][0], cell[1] - here[i][1]))
    return actions


@njit(cache=True)
def _proposals(free, dist, moves, num_moves, positions, active, scratch, out, no_keys):
    """`pibt_proposals` over the B states: each state's PIBT step, farthest agents first, tie draws from
    one fixed seed (so the proposal is a function of the state)."""
    states, n = positions.shape[0], positions.shape[1]
    unfixed = np.zeros(n, dtype=np.bool_)
    key = np.zeros(n, dtype=np.int64)
    for b in range(states):
        for i in range(n):
            key[i] = -dist[i, positions[b, i, 0], positions[b, i, 1]] if active[b, i] else 1
        order_all = np.argsort(key, kind="mergesort")
        m = 0
        for i in range(n):
            m += active[b, i]
        rng = np.zeros(1, dtype=np.uint64)
        pibt_step(
            free, dist, moves, num_moves, positions[b], active[b], order_all[:m], unfixed, rng, scratch, out[b], no_keys
        )


def pibt_proposals(free: np.ndarray, dist: np.ndarray, positions: np.ndarray, active: np.ndarray) -> np.ndarray:
    """(B, n) int64: the joint action one PIBT step proposes in each of B states (positions (B, n, 2),
    active (B, n)), with the agents farthest from their goals first (ties by index) and a fixed seed for
    the tie draws: a deterministic function of the state, used as a network input (policies.features)."""
    positions = np.ascontiguousarray(positions, dtype=np.int64)
    active = np.ascontiguousarray(active, dtype=np.bool_)
    rows, cols = free.shape
    moves, num_moves = move_table(free)
    out = np.zeros(active.shape, dtype=np.int64)
    _proposals(
        np.ascontiguousarray(free),
        dist,
        moves,
        num_moves,
        positions,
        active,
        make_pibt_scratch(rows, cols, active.shape[1]),
        out,
        DISTANCE_ORDER,
    )
    return out


class ElapsedPriorities:
    """PIBT's priorities over an episode: the steps since each agent last stood on its goal, plus a tie-break
    in [0, 1) drawn once per episode, so an agent that waits long rises and one on its goal yields.

    In lifelong MAPF an agent never stands on its goal at a decision (it got its next one on arrival): a goal
    that changed since the last update counts as reached, so the agent starts again from the bottom.
    """

    def __init__(self, num_agents: int, rng: np.ndarray):
        self.last_on_goal = np.zeros(num_agents, dtype=np.int64)  # the last step each agent stood on its goal
        self.tie = np.array([random_unit(rng) for _ in range(num_agents)], dtype=np.float64)
        self._goals: np.ndarray | None = None  # the goals of the last update

    def update(self, positions: np.ndarray, goals: np.ndarray, step: int) -> np.ndarray:
        """The (n,) float64 priorities at `step`, after noting who stands on their goal now."""
        on_goal = np.all(positions == goals, axis=1)
        if self._goals is not None and self._goals.shape == goals.shape:
            on_goal |= np.any(self._goals != goals, axis=1)
        self._goals = goals.copy()
        self.last_on_goal[on_goal] = step
        self.last_on_goal = np.minimum(self.last_on_goal, step)  # a restored earlier snapshot
        return (step - self.last_on_goal) + self.tie


def priority_order(priorities: np.ndarray, active: np.ndarray) -> np.ndarray:
    """Active agents from the highest priority down (ties, which the tie-breaks make unlikely, by index)."""
    agents = np.flatnonzero(active)
    return agents[np.argsort(-priorities[agents], kind="stable")].astype(np.int64)


class PIBTPolicy(AgentInterface):
    """PIBT as a per-step policy: priority inheritance and backtracking over the active agents.

    See the module docstring for priorities, tie-breaking and how the env executes the proposals.
    """

    def __init__(self, seed: int = 0, settings: EnvSettings | None = None):
        self.seed = check_seed(seed)
        self._input = AgentInput(settings, lifelong=True)
        self._tracker = EpisodeTracker()
        self._goal_tables: GoalDistanceCache | None = None  # lifelong MAPF: tables per goal cell
        self._keys = DISTANCE_ORDER  # lifelong MAPF: (n, 5) distances after each action, what PIBT sorts on
        self._scratch: PIBTScratch | None = None
        self._dist: np.ndarray | None = None  # (n, rows, cols) BFS distances of the current scenario
        self._moves: np.ndarray | None = (
            None  # (rows, cols, 5) and (rows, cols): the map's `envs.grid_tables.move_table`
        )
        self._num_moves: np.ndarray | None = None
        self._unfixed: np.ndarray | None = None  # (n,) bool, all False: no agent's action is given
        self.reset()

    def reset(self) -> None:
        self._tracker.clear()  # the next act() starts a new episode
        self._input.reset()
        self._rng = new_rng(self.seed)
        self._priorities = ElapsedPriorities(0, self._rng)

    def act(self, source: Any) -> np.ndarray:
        world, state = self._input.read(source)
        goals = state.current_goals(world)
        if self._tracker.observe(world, state.step) == Continuity.NEW_EPISODE:
            self._start_episode(world, goals)
        if self._goal_tables is not None:
            self._goal_tables.update(goals)
            t = self._goal_tables
            action_keys(t.tables, t.slot, self._moves, self._num_moves, state.positions, state.active, self._keys)
        n = world.num_agents
        priorities = self._priorities.update(state.positions, goals, state.step)
        order = priority_order(priorities, state.active)
        out = np.zeros(n, dtype=np.int64)
        pibt_step(
            world.free,
            self._dist,
            self._moves,
            self._num_moves,
            state.positions,
            state.active,
            order,
            self._unfixed,
            self._rng,
            self._scratch,
            out,
            self._keys,
        )
        return out

    def _start_episode(self, world, goals: np.ndarray) -> None:
        self._rng = new_rng(self.seed)
        n = world.num_agents
        rows, cols = world.free.shape
        if self._input.lifelong:  # goals change: tables per goal cell, read through the keys
            self._goal_tables = GoalDistanceCache(world.free, goals)
            self._keys = np.zeros((n, NUM_ACTIONS), dtype=np.float64)
            self._dist = _NO_TABLES
        else:
            self._goal_tables, self._keys = None, DISTANCE_ORDER
            self._dist = goal_distances(world.free, world.goals)
        self._moves, self._num_moves = move_table(world.free)
        self._unfixed = np.zeros(n, dtype=np.bool_)
        if (
            self._scratch is None
            or self._scratch.next_cell.shape[0] != n
            or self._scratch.occupied_now.shape[0] != rows * cols
        ):
            self._scratch = make_pibt_scratch(rows, cols, n)
        self._priorities = ElapsedPriorities(n, self._rng)
