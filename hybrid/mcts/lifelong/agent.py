"""`LifelongMAMCTS` ("lifelong_mamcts"): MCTS over the moves of the k agents that matter most now, on top of PIBT.

Each decision:

1. PIBT's joint action (the priorities of `policies.PIBTPolicy`: steps since each agent last reached a goal,
   so in lifelong MAPF an agent that just got a new goal yields; plus `BOOST` for a boosted agent) is the
   default.
2. Boosts (`boosts`, `boost_horizon`, `boost_after`, `boost_runs`, `boost_budget`): an agent that has not come
   nearer its goal for a multiple of `boost_after` decisions is a candidate for top priority until it reaches
   its goal or `boost_horizon` steps pass; the best candidate is boosted only if paired rollouts of
   `boost_horizon` steps (common random numbers) find it better than no boost by more than `margin` standard
   errors and `min_gain`. PIBT alone keeps some jams for ever (two agents in a corridor, each waiting for the
   other's side: their priorities rise together and the tie-break never changes): a strict priority makes
   one push the other back to where they can pass. Skipped where the rollouts would pass `boost_budget`
   agent-steps (large teams).
3. The tree agents: the k active agents with the highest score, where an agent scores for waiting off its
   goal in PIBT's joint action, for a move away from its goal, for being near it, and for the agents
   crowding its 5x5 neighbourhood (`pick_tree_agents`).
4. A tree with one level per tree agent (MAMCTS) over their moves, PUCT with PIBT's move as the preferred
   child; the other agents are planned by PIBT around the decided ones; each leaf is played out by
   `horizon` steps of PIBT scoring goals reached, discounted, plus a progress term (`kernels.rollout_value`).
5. The tree's most visited joint action replaces PIBT's only if paired rollouts (`check_runs`, common random
   numbers, fresh seeds) estimate it better by more than `margin` standard errors and by more than `min_gain`:
   otherwise PIBT's is played.

An agent that reaches its goal in a rollout stays parked there (the default: as good on the tuning set and
cheaper) or, with `resample_goals`, gets a next goal drawn by the planner's own generator over its component;
with `future_goals` (off by default) it first takes its next `FUTURE_GOALS` known goals in turn, read from
the MAPF observation of `MAPFEnv(..., future_goals=2)` or the env (`future_goals_needed` says how many).
Deterministic given the seed (iteration counts; `time_budget` seconds per decision stops early and is then
not deterministic). Searching nothing (`iterations=0` or `tree_agents=0`) is exactly `pibt`: no boosts
either. The same search plans classic MAPF ("finish": arrivals leave the grid; "nothing": leaving a goal
costs its arrival back).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from envs.grid_tables import GoalDistances, goal_distances, move_table
from envs.lifelong import GoalPool
from envs.random import new_rng
from envs.rules import MOVES, RESTART
from envs.settings import EnvSettings
from envs.state import World
from hybrid.errors import ConfigError
from hybrid.mcts.lifelong import kernels as K
from policies.base import Continuity, EpisodeTracker, PolicyError, check_seed
from policies.interface import AgentInput, AgentInterface
from policies.pibt import DISTANCE_ORDER, ElapsedPriorities, pibt_step, priority_order

CACHE_BYTES = 128 * 2**20  # the most memory the per-map cache of drawn goals' BFS tables takes
CHUNK = 8  # iterations between two looks at the clock under a time budget
BOOST = 1 << 20  # added to a boosted agent's priority (steps since its last goal): above every unboosted one
# The kernels' leading arguments before `last` (map, moves, distances, goal tables, rules, positions, goals,
# future goals, active) and after it (tie-breaks, step, step limit).
Head = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, Any, int, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray
]
Tail = tuple[np.ndarray, int, int]
SEARCH_STREAM = 0x6C69666500000000  # mixed into the seed of the search's own generator
FUTURE_GOALS = 2  # known next goals a rollout takes with future_goals=True (what the benchmark gives RHCR)


def _positive_int(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ConfigError(f"lifelong_mamcts: {name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _number(name: str, value: Any, low: float, high: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or not low <= value <= high:
        raise ConfigError(f"lifelong_mamcts: {name} must be a number in [{low}, {high}], got {value!r}")
    return float(value)


def pick_tree_agents(
    dist: np.ndarray, positions: np.ndarray, goals: np.ndarray, active: np.ndarray, default: np.ndarray,
    priorities: np.ndarray, k: int, shape: tuple[int, int],
) -> np.ndarray:  # fmt: skip
    """The k (or fewer) active agents most worth searching, highest score first (ties: higher priority):
    +2 for waiting off its goal in the default joint action, +2 for a move away from its goal, +1 within 2
    cells of its goal, +0.25 per other agent in its 5x5 neighbourhood."""
    agents = np.flatnonzero(active)
    if k == 0 or agents.size == 0:
        return np.zeros(0, dtype=np.int64)
    pos = positions[agents]
    here = dist[agents, pos[:, 0], pos[:, 1]]
    to = pos + MOVES[default[agents]]
    there = dist[agents, to[:, 0], to[:, 1]]
    on_goal = np.all(pos == goals[agents], axis=1)
    occupancy = np.zeros((shape[0] + 4, shape[1] + 4), dtype=np.int64)
    np.add.at(occupancy, (pos[:, 0] + 2, pos[:, 1] + 2), 1)
    window = np.zeros((shape[0] + 5, shape[1] + 5), dtype=np.int64)
    window[1:, 1:] = occupancy.cumsum(0).cumsum(1)
    r, c = pos[:, 0], pos[:, 1]  # the 5x5 window of (r, c) is padded rows r..r+4, cols c..c+4
    crowd = window[r + 5, c + 5] - window[r, c + 5] - window[r + 5, c] + window[r, c] - 1
    score = 2.0 * ((default[agents] == 0) & ~on_goal) + 2.0 * (there > here) + 1.0 * (here <= 2) + 0.25 * crowd
    ranked = np.lexsort((-priorities[agents], -score))
    return agents[ranked[:k]].astype(np.int64)


class LifelongMAMCTS(AgentInterface):
    """MCTS for lifelong MAPF over PIBT (module docstring); `act(observation)` -> (n,) int64."""

    def __init__(
        self,
        seed: int = 0,
        settings: EnvSettings | None = None,
        iterations: int = 32,
        tree_agents: int = 4,
        horizon: int = 8,
        gamma: float = 0.95,
        progress: float = 0.1,
        c_p: float = 1.0,
        prior: float = 0.5,
        scenarios: int = 8,
        check_runs: int = 8,
        margin: float = 1.0,
        min_gain: float = 0.0,
        resample_goals: bool = False,
        boosts: int = 2,
        boost_horizon: int = 24,
        boost_after: int = 4,
        boost_runs: int = 8,
        boost_budget: int = 1 << 16,
        future_goals: bool = False,
        time_budget: float | None = None,
    ):
        self.seed = check_seed(seed)
        self.iterations = _positive_int("iterations", iterations, 0)
        self.tree_agents = _positive_int("tree_agents", tree_agents, 0)
        self.horizon = _positive_int("horizon", horizon, 1)
        self.gamma = _number("gamma", gamma, 0.0, 1.0)
        self.progress = _number("progress", progress, 0.0)
        self.c_p = _number("c_p", c_p, 0.0)
        self.prior = _number("prior", prior, 0.0, 1.0)
        self.scenarios = _positive_int("scenarios", scenarios, 1)
        self.check_runs = _positive_int("check_runs", check_runs, 0)
        self.margin = _number("margin", margin, -math.inf)
        self.min_gain = _number("min_gain", min_gain, 0.0)
        if not isinstance(resample_goals, (bool, np.bool_)):
            raise ConfigError(f"lifelong_mamcts: resample_goals must be true or false, got {resample_goals!r}")
        self.resample_goals = bool(resample_goals)
        self.boosts = _positive_int("boosts", boosts, 0)
        self.boost_horizon = _positive_int("boost_horizon", boost_horizon, 1)
        self.boost_after = _positive_int("boost_after", boost_after, 1)
        self.boost_runs = _positive_int("boost_runs", boost_runs, 1)
        self.boost_budget = _positive_int("boost_budget", boost_budget, 0)
        if not isinstance(future_goals, (bool, np.bool_)):
            raise ConfigError(f"lifelong_mamcts: future_goals must be true or false, got {future_goals!r}")
        self.future_goals = bool(future_goals)
        self.future_goals_needed = FUTURE_GOALS if self.future_goals else 0  # what hybrid.eval's env must carry
        self.time_budget = None if time_budget is None else _number("time_budget", time_budget, 0.0)
        self._input = AgentInput(settings, lifelong=True)
        self._episodes = EpisodeTracker()
        self._tables: K.GoalTables | None = None
        self._map: np.ndarray | None = None
        self.stats = {"decisions": 0, "deviations": 0, "checked": 0, "boosts": 0}  # how often it overrode PIBT
        self.reset()

    def reset(self) -> None:
        self._episodes.clear()
        self._input.reset()
        self._rng = new_rng(self.seed)
        self._search_rng = new_rng(SEARCH_STREAM ^ self.seed)
        self._priorities = ElapsedPriorities(0, self._rng)
        self._goal_distances: GoalDistances | None = None
        self._boost_until = np.zeros(0, dtype=np.int64)  # (n,) the step each agent's boost ends (0: none)
        self._boost_goal = np.zeros((0, 2), dtype=np.int64)  # (n, 2) the goal it was boosted for
        self._stall = np.zeros(0, dtype=np.int64)  # (n,) decisions since each agent last came nearer its goal
        self._nearest = np.zeros(0, dtype=np.int64)  # (n,) its nearest distance to its current goal so far
        self._stall_goals = np.zeros((0, 2), dtype=np.int64)  # (n, 2) the goals those are about

    def act(self, source: Any) -> np.ndarray:
        world, state = self._input.read(source)
        n = world.num_agents
        if n == 0:
            return np.zeros(0, dtype=np.int64)
        goals = np.ascontiguousarray(state.current_goals(world), dtype=np.int64)
        if self._episodes.observe(world, state.step) == Continuity.NEW_EPISODE:
            self._start_episode(world, goals)
        dist = self._goal_distances.update(goals) if self._goal_distances is not None else self._dist
        priorities = self._priorities.update(state.positions, goals, state.step)
        self._note_stalls(dist, state.positions, goals)
        future = self._future(source, world, state, n)
        return self._decide(world, state, goals, future, dist, priorities, self._live_boosts(goals, state.step))

    def _future(self, source: Any, world: World, state, n: int) -> np.ndarray:
        """(n, k, 2) int64: each agent's next k known goals (k = 0 without future_goals), from the MAPF
        observation's "future_goals" or the env itself (`act(env)`)."""
        if not self.future_goals:
            return np.zeros((n, 0, 2), dtype=np.int64)
        k = self.future_goals_needed
        given = source.get("future_goals") if isinstance(source, Mapping) else None
        if given is not None and np.ndim(given) == 3 and np.shape(given)[:2] == (n, k):
            return np.ascontiguousarray(given, dtype=np.int64)
        if callable(getattr(source, "upcoming_goals", None)):
            return np.ascontiguousarray(source.upcoming_goals(k), dtype=np.int64)
        raise PolicyError(
            f"lifelong_mamcts: future_goals=true needs each agent's next {k} goals: act on the env or on a MAPF "
            f"observation of MAPFEnv(..., future_goals={k}), or build it with future_goals=false"
        )

    def _note_stalls(self, dist: np.ndarray, positions: np.ndarray, goals: np.ndarray) -> None:
        """Count, per agent, the decisions since it last came nearer its goal (0 on a new goal)."""
        here = dist[np.arange(len(positions)), positions[:, 0], positions[:, 1]]
        fresh = np.any(self._stall_goals != goals, axis=1)
        nearer = fresh | (here < self._nearest)
        self._nearest = np.where(nearer, here, self._nearest)
        self._stall = np.where(nearer, 0, self._stall + 1)
        self._stall_goals = goals.copy()

    def _live_boosts(self, goals: np.ndarray, step: int) -> np.ndarray:
        """(n,) bool: the agents whose boost holds at `step` (not expired, still on the goal it was given for)."""
        live = (self._boost_until > step) & np.all(self._boost_goal == goals, axis=1)
        self._boost_until[~live] = 0
        return live

    def _start_episode(self, world: World, goals: np.ndarray) -> None:
        self._rng = new_rng(self.seed)  # PIBT's own draws, as policies.PIBTPolicy makes them
        self._search_rng = new_rng(SEARCH_STREAM ^ self.seed)  # the rollouts' seeds
        n = world.num_agents
        rows, cols = world.free.shape
        free = np.ascontiguousarray(world.free, dtype=np.bool_)
        if world.on_target == RESTART:
            self._goal_distances = GoalDistances(free, goals)
        else:  # a writable copy: the kernels' signature is one for both modes
            self._goal_distances = None
            self._dist = np.array(goal_distances(free, world.goals))
        self._moves, self._num_moves = move_table(free)
        if self._map is None or self._map.shape != free.shape or not np.array_equal(self._map, free):
            self._map = free
            self._tables = _goal_tables(free)
        self._scratch = K.make_scratches(rows, cols, n)
        self._claimed = np.zeros(rows * cols, dtype=np.int64)
        self._priorities = ElapsedPriorities(n, self._rng)
        self._boost_until = np.zeros(n, dtype=np.int64)
        self._boost_goal = np.zeros((n, 2), dtype=np.int64)
        self._stall = np.zeros(n, dtype=np.int64)
        self._nearest = np.zeros(n, dtype=np.int64)
        self._stall_goals = np.full((n, 2), -1, dtype=np.int64)

    def _decide(
        self, world: World, state, goals: np.ndarray, future: np.ndarray, dist: np.ndarray, priorities: np.ndarray,
        boosted: np.ndarray,
    ) -> np.ndarray:  # fmt: skip
        free, n = self._map, world.num_agents
        assert free is not None  # set by _start_episode
        positions = np.ascontiguousarray(state.positions, dtype=np.int64)
        active = np.ascontiguousarray(state.active, dtype=np.bool_)
        priorities = priorities + BOOST * boosted
        order = priority_order(priorities, active)
        pscratch, ws, sim = self._scratch
        fill_seed = self._rng[0]  # the tree's joint actions break PIBT's ties as the default does
        default = np.zeros(n, dtype=np.int64)
        pibt_step(
            free,
            dist,
            self._moves,
            self._num_moves,
            positions,
            active,
            order,
            sim.unfixed,
            self._rng,
            pscratch,
            default,
            DISTANCE_ORDER,
        )  # exactly policies.PIBTPolicy's action (its generator too)
        self.stats["decisions"] += 1
        tree = pick_tree_agents(dist, positions, goals, active, default, priorities, self.tree_agents, free.shape)
        if tree.size == 0 or self.iterations == 0:
            return default
        last = self._priorities.last_on_goal - BOOST * boosted  # the rollouts' priorities: the played ones
        head: Head = (
            free, self._moves, self._num_moves, dist, self._tables, world.collision, world.on_target, positions,
            goals, future, active,
        )  # fmt: skip
        tail: Tail = (self._priorities.tie, state.step, world.max_episode_steps)  # the kernels' arguments after `last`
        shaping = (self.horizon, self.gamma, self.progress, self.resample_goals)
        candidates = self._boost_candidates(active, boosted, priorities)
        boost = self._pick_boost(head, last, tail, candidates, priorities, fill_seed, default) if candidates else None
        if boost is not None:
            a, order, default = boost
            self._boost_until[a], self._boost_goal[a] = state.step + self.boost_horizon, goals[a]
            last[a] -= BOOST  # in place: the array the kernels read below
            self.stats["boosts"] += 1
        edges = K.make_edges(self.iterations + 1)
        self._claimed[:] = 0
        seeds = K.draw_seeds(self._search_rng, self.scenarios)
        deadline = None if self.time_budget is None else time.perf_counter() + self.time_budget
        done = 0
        while done < self.iterations:
            stop = self.iterations if deadline is None else min(self.iterations, done + CHUNK)
            K.tree_iterations(*head, last, *tail, order, tree, default, fill_seed, seeds, done, stop, *shaping,
                              self.c_p, self.prior, edges, self._claimed, pscratch, ws, sim)  # fmt: skip
            done = stop
            if deadline is not None and time.perf_counter() > deadline:
                break
        chosen = np.zeros(tree.size, dtype=np.int64)
        levels = K.best_moves(edges, tree, chosen)
        fixed = np.zeros(n, dtype=np.bool_)
        action = np.zeros(n, dtype=np.int64)
        fixed[tree[:levels]] = True
        action[tree[:levels]] = chosen[:levels]
        K.fill_actions(free, dist, self._moves, self._num_moves, positions, active, order, fixed, fill_seed,
                       pscratch, action)  # fmt: skip
        if np.array_equal(action, default):
            return default
        if self.check_runs > 0:
            self.stats["checked"] += 1
            check = K.draw_seeds(self._search_rng, self.check_runs)
            values = K.paired_values(
                *head, last, *tail, np.stack([action, default]), check, *shaping, pscratch, ws, sim
            )
            diff = values[0] - values[1]
            spread = diff.std(ddof=1) / math.sqrt(diff.size) if diff.size > 1 else 0.0
            if not diff.mean() > max(self.margin * spread, self.min_gain):
                return default
        self.stats["deviations"] += 1
        return action

    def _boost_candidates(self, active: np.ndarray, boosted: np.ndarray, priorities: np.ndarray) -> list[int]:
        """Up to `boosts` agents worth a boost now: active, unboosted, stalled for a multiple of `boost_after`
        decisions (so a long jam is retried every `boost_after` steps, not every step), longest stall first;
        fewer where their rollouts (and the unboosted one's) would pass `boost_budget` agent-steps."""
        work = self.boost_runs * self.boost_horizon * len(active)
        room = min(self.boosts, self.boost_budget // work - 1)
        if room <= 0:
            return []
        stall = self._stall
        ok = active & ~boosted & (stall >= self.boost_after) & (stall % self.boost_after == 0)
        agents = np.flatnonzero(ok)
        ranked = agents[np.lexsort((-priorities[agents], -stall[agents]))]
        return [int(a) for a in ranked[:room]]

    def _pick_boost(
        self, head: Head, last: np.ndarray, tail: Tail, candidates: list[int], priorities: np.ndarray,
        fill_seed: np.uint64, default: np.ndarray,
    ) -> tuple[int, np.ndarray, np.ndarray] | None:  # fmt: skip
        """The candidate agent whose boost (top priority until it reaches its goal or `boost_horizon` steps pass)
        paired rollouts of `boost_horizon` steps find best, if better than no boost by more than `margin`
        standard errors and `min_gain`: (agent, the boosted order, PIBT's joint action under it); else None.
        This is what unties a jam PIBT keeps (two agents in a corridor, each waiting for the other's side):
        with a strict priority the boosted one pushes the other back to where they can pass."""
        free, moves, num_moves, dist, positions, active = head[0], head[1], head[2], head[3], head[7], head[10]
        pscratch, ws, sim = self._scratch
        seeds = K.draw_seeds(self._search_rng, self.boost_runs)
        shaping = (self.boost_horizon, self.gamma, self.progress, self.resample_goals)

        def values(joint: np.ndarray, boosted_last: np.ndarray) -> np.ndarray:
            return K.paired_values(*head, boosted_last, *tail, joint[None, :], seeds, *shaping, pscratch, ws, sim)[0]

        base = values(default, last)
        best: tuple[float, int, np.ndarray, np.ndarray] | None = None
        for a in candidates:
            boosted = priorities.copy()
            boosted[a] += BOOST
            order = priority_order(boosted, active)
            joint = np.zeros(positions.shape[0], dtype=np.int64)
            K.fill_actions(free, dist, moves, num_moves, positions, active, order, sim.unfixed, fill_seed,
                           pscratch, joint)  # fmt: skip
            boosted_last = last.copy()
            boosted_last[a] -= BOOST
            diff = values(joint, boosted_last) - base
            spread = diff.std(ddof=1) / math.sqrt(diff.size) if diff.size > 1 else 0.0
            if diff.mean() > max(self.margin * spread, self.min_gain) and (best is None or diff.mean() > best[0]):
                best = (float(diff.mean()), a, order, joint)
        return None if best is None else best[1:]

    def __repr__(self) -> str:
        return f"LifelongMAMCTS(seed={self.seed}, iterations={self.iterations}, tree_agents={self.tree_agents})"


def _goal_tables(free: np.ndarray) -> K.GoalTables:
    """An empty cache of BFS tables for `free` (at most CACHE_BYTES of them) and its components."""
    rows, cols = free.shape
    pool = GoalPool.for_map(free, None, 0)
    slots = max(1, min(int(free.sum()), CACHE_BYTES // (rows * cols * 8)))
    return K.GoalTables(
        np.full(rows * cols, K.NO_SLOT, dtype=np.int64),
        np.zeros((slots, rows, cols), dtype=np.int64),
        np.zeros(1, dtype=np.int64),
        np.zeros(rows * cols, dtype=np.int64),
        pool.cells,
        pool.offsets,
        pool.group,
    )
