"""`LifelongMAMCTS` ("lifelong_mamcts"): MCTS over the moves of the k agents that matter most now, on top of PIBT.

Each decision:

1. PIBT's joint action (the priorities of `policies.PIBTPolicy`: steps since each agent last reached a goal,
   so in lifelong MAPF an agent that just got a new goal yields) is the default.
2. The tree agents: the k active agents with the highest score, where an agent scores for waiting off its
   goal in PIBT's joint action, for a move away from its goal, for being near it, and for the agents
   crowding its 5x5 neighbourhood (`pick_tree_agents`).
3. A tree with one level per tree agent (MAMCTS) over their moves, PUCT with PIBT's move as the preferred
   child; the other agents are planned by PIBT around the decided ones; each leaf is played out by
   `horizon` steps of PIBT scoring goals reached, discounted, plus a progress term (`kernels.rollout_value`).
4. The tree's most visited joint action replaces PIBT's only if paired rollouts (`check_runs`, common random
   numbers, fresh seeds) estimate it better by more than `margin` standard errors and by more than `min_gain`:
   otherwise PIBT's is played.

An agent that reaches its goal in a rollout stays parked there (the default: as good on the tuning set and
cheaper) or, with `resample_goals`, gets a next goal drawn by the planner's own generator over its component;
never from the env's generators: known future goals are not used. Deterministic given the seed (iteration
counts; `time_budget` seconds per decision stops early and is then not deterministic). The same search
plans classic MAPF ("finish": arrivals leave the grid; "nothing": leaving a goal costs its arrival back).
"""

from __future__ import annotations

import math
import time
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
from policies.base import Continuity, EpisodeTracker, check_seed
from policies.interface import AgentInput, AgentInterface
from policies.pibt import DISTANCE_ORDER, ElapsedPriorities, pibt_step, priority_order

CACHE_BYTES = 128 * 2**20  # the most memory the per-map cache of drawn goals' BFS tables takes
CHUNK = 8  # iterations between two looks at the clock under a time budget
SEARCH_STREAM = 0x6C69666500000000  # mixed into the seed of the search's own generator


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
        self.time_budget = None if time_budget is None else _number("time_budget", time_budget, 0.0)
        self._input = AgentInput(settings, lifelong=True)
        self._episodes = EpisodeTracker()
        self._tables: K.GoalTables | None = None
        self._map: np.ndarray | None = None
        self.stats = {"decisions": 0, "deviations": 0, "checked": 0}  # how often the search overrode PIBT
        self.reset()

    def reset(self) -> None:
        self._episodes.clear()
        self._input.reset()
        self._rng = new_rng(self.seed)
        self._search_rng = new_rng(SEARCH_STREAM ^ self.seed)
        self._priorities = ElapsedPriorities(0, self._rng)
        self._goal_distances: GoalDistances | None = None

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
        return self._decide(world, state, goals, dist, priorities)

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

    def _decide(self, world: World, state, goals: np.ndarray, dist: np.ndarray, priorities: np.ndarray) -> np.ndarray:
        free, n = self._map, world.num_agents
        assert free is not None  # set by _start_episode
        positions = np.ascontiguousarray(state.positions, dtype=np.int64)
        active = np.ascontiguousarray(state.active, dtype=np.bool_)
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
        last = self._priorities.last_on_goal.copy()
        common = (
            free, self._moves, self._num_moves, dist, self._tables, world.collision, world.on_target, positions,
            goals, active, last, self._priorities.tie, state.step, world.max_episode_steps,
        )  # fmt: skip
        shaping = (self.horizon, self.gamma, self.progress, self.resample_goals)
        edges = K.make_edges(self.iterations + 1)
        self._claimed[:] = 0
        seeds = K.draw_seeds(self._search_rng, self.scenarios)
        deadline = None if self.time_budget is None else time.perf_counter() + self.time_budget
        done = 0
        while done < self.iterations:
            stop = self.iterations if deadline is None else min(self.iterations, done + CHUNK)
            K.tree_iterations(*common, order, tree, default, fill_seed, seeds, done, stop, *shaping,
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
            values = K.paired_values(*common, np.stack([action, default]), check, *shaping, pscratch, ws, sim)
            diff = values[0] - values[1]
            spread = diff.std(ddof=1) / math.sqrt(diff.size) if diff.size > 1 else 0.0
            if not diff.mean() > max(self.margin * spread, self.min_gain):
                return default
        self.stats["deviations"] += 1
        return action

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
