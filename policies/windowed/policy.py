"""`WindowedPolicy`: rolling-horizon planning for lifelong MAPF (in the spirit of RHCR and of windowed PIBT + LNS).

Every `replan_every` steps it plans a window of `window` steps for all agents toward their current goals, and
executes it step by step until the next replan (default window: `auto_window`, 32 steps up to 2,048 agents, down
to 16 from 4,096; default 100 LNS iterations: both chosen on generated warehouses, see docs/lifelong.md):

1. two first plans: a PIBT rollout over the window from now (`search.pibt_rollout`), and the previous plan
   shifted by the steps executed since, extended by PIBT to the window's end; the one of lower window cost
   (`kernels`: the summed distance to go over the window's steps) is kept, so improvements carry over;
2. LNS over the window (`search.lns_iterations`): `iterations` iterations (deterministic given the seed), or
   fewer when the optional `time_budget` (seconds per replan) runs out first;
3. the first step of the plan is the joint action, checked (moves onto free neighbours, no two agents in one
   cell, no swaps); PIBT's own action replaces it if the check fails.

The window cost (`kernels`) charges each agent its distance to go at every step of the window plus
`arrival_weight` (default 16; 0 = distances only) per step for each chain goal not yet reached, so arrivals
count beyond the distance they save: without it a jam where nobody arrives can cost no more than the detours
that untie it, and the search keeps the jam (lifelong MAPF only; classic MAPF plans on distances).

`future_goals=False` (the default) plans toward the current goals only: an agent that reaches its goal inside
the window counts its arrival and then heads nowhere new. With `future_goals=True` the window continues each
agent along its next `chain - 1` goals (known future goals, what the benchmark gives RHCR): they are read from
the env (`act(env)`, `MAPFEnv.upcoming_goals`); an observation does not carry them, and acting on one raises
a `PolicyError`. Results with it on must say so. Under classic MAPF (`on_target` other than "restart") the
window plans toward the fixed goals and an agent pays for every step off its goal.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from envs.goal_tables import GoalDistanceCache, action_keys
from envs.grid_tables import move_table
from envs.lifelong import upcoming_goals
from envs.random import new_rng
from envs.settings import EnvSettings
from policies.base import Continuity, EpisodeTracker, PolicyError, check_seed
from policies.interface import AgentInput, AgentInterface
from policies.lns import neighbour_table
from policies.pibt import ElapsedPriorities, make_pibt_scratch, pibt_step, priority_order
from policies.windowed.kernels import fill_occupancy, make_astar_scratch
from policies.windowed.search import lns_iterations, make_lns_work, pibt_rollout, plan_costs
from policies.windowed.tables import goal_chains

NO_TABLES = np.zeros((1, 1, 1), dtype=np.int64)  # pibt_step's dist when keys are given (never read)
CHUNK = 8  # LNS iterations per compiled call between two looks at the clock (with a time budget)
WINDOW_RANGE = (16, 32)  # the default window's least and most steps (`auto_window`)
ROLLOUT_STEPS = (
    65_536  # the default window keeps agents x window at most this (the PIBT rollout's work) past 2,048 agents
)
ACTION_OF_DELTA = np.array([[-1, 1, -1], [3, 0, 4], [-1, 2, -1]], dtype=np.int64)  # [dr + 1, dc + 1] -> action


def _positive_int(value: object, name: str, low: int = 1) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or int(value) < low:
        raise PolicyError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def auto_window(num_agents: int) -> int:
    """The default window for `num_agents` agents: 32 steps (chosen on generated warehouses) up to 2,048 agents,
    then shorter, down to 16 from 4,096 agents on, so the PIBT rollout (O(agents x window)) keeps a 10,000-agent
    decision well under a second."""
    low, high = WINDOW_RANGE
    return max(low, min(high, ROLLOUT_STEPS // max(1, num_agents)))


def joint_action(free: np.ndarray, positions: np.ndarray, nxt: np.ndarray) -> np.ndarray | None:
    """The joint action that moves every agent from `positions` to `nxt` (both (n, 2)), or None unless each move
    is a wait or a step onto a free neighbour and no two agents share a cell or swap (soft collisions' rules)."""
    delta = nxt - positions
    if (np.abs(delta).sum(axis=1) > 1).any():
        return None
    rows, cols = free.shape
    if ((nxt < 0) | (nxt >= (rows, cols))).any() or not free[nxt[:, 0], nxt[:, 1]].all():
        return None
    now_flat, next_flat = positions[:, 0] * cols + positions[:, 1], nxt[:, 0] * cols + nxt[:, 1]
    if len(np.unique(next_flat)) < len(next_flat):
        return None
    holder = np.full(rows * cols, -1, dtype=np.int64)
    holder[now_flat] = np.arange(len(now_flat))
    j = holder[next_flat]
    other = (j >= 0) & (j != np.arange(len(j)))
    if (next_flat[j[other]] == now_flat[other]).any():
        return None
    return ACTION_OF_DELTA[delta[:, 0] + 1, delta[:, 1] + 1]


class WindowedPolicy(AgentInterface):
    """Rolling-horizon window planning (PIBT rollout + LNS over the window); see the module docstring."""

    def __init__(
        self,
        seed: int = 0,
        settings: EnvSettings | None = None,
        window: int | None = None,
        replan_every: int = 1,
        iterations: int = 100,
        neighbourhood: int = 8,
        time_budget: float | None = None,
        future_goals: bool = False,
        chain: int = 3,
        arrival_weight: int = 16,
    ):
        self.seed = check_seed(seed)
        self._input = AgentInput(settings, lifelong=True)
        self.window = None if window is None else _positive_int(window, "window")
        self.replan_every = _positive_int(replan_every, "replan_every")
        if self.replan_every > (self.window or WINDOW_RANGE[0]):
            shortest = self.window or f"{WINDOW_RANGE[0]}, the shortest default one"
            raise PolicyError(f"replan_every ({replan_every}) must be at most the window ({shortest})")
        self.horizon: int = self.window or WINDOW_RANGE[1]  # the window in use (set per episode: `auto_window`)
        self.iterations = _positive_int(iterations, "iterations", 0)
        self.neighbourhood = _positive_int(neighbourhood, "neighbourhood")
        if time_budget is not None and (isinstance(time_budget, bool) or not float(time_budget) > 0):
            raise PolicyError(f"time_budget must be a positive number of seconds or None, got {time_budget!r}")
        self.time_budget = None if time_budget is None else float(time_budget)
        if not isinstance(future_goals, (bool, np.bool_)):
            raise PolicyError(f"future_goals must be True or False, got {future_goals!r}")
        self.future_goals = bool(future_goals)
        if self.future_goals and not self._input.lifelong:
            raise PolicyError("future_goals=True is for lifelong MAPF (on_target='restart'); build it without")
        self.chain = _positive_int(chain, "chain") if self.future_goals else 1
        self.arrival_weight = _positive_int(arrival_weight, "arrival_weight", 0)
        self._weight = self.arrival_weight if self._input.lifelong else 0  # classic MAPF: arrivals never count
        self.future_goals_needed = self.chain - 1  # what an env's MAPF observation must carry (MAPFEnv(future_goals=))
        self._tracker = EpisodeTracker()
        self._kept_tables: GoalDistanceCache | None = None  # BFS tables per goal cell, kept while the map lasts
        self.stats = {"replans": 0, "fallbacks": 0, "accepted": 0, "warm_kept": 0}
        self.reset()

    def reset(self) -> None:
        self._tracker.clear()
        self._input.reset()
        self._rng = new_rng(self.seed)
        self._priorities = ElapsedPriorities(0, self._rng)
        self._paths: np.ndarray | None = None  # (n, T + 1) flat cells of the plan made at step self._plan_step
        self._plan_step = -1

    def act(self, source: Any) -> np.ndarray:
        world, state = self._input.read(source)
        if world.num_agents == 0:  # nothing to plan (the compiled search assumes a team)
            return np.zeros(0, dtype=np.int64)
        goals = state.current_goals(world)
        if self._tracker.observe(world, state.step) == Continuity.NEW_EPISODE:
            self._start_episode(world, goals)
        chain = self._chain(source, world, state, goals)
        self._tables.update(goals)  # each agent holds its current goal's table (sized from the first goals)
        flat_goals, slots, tails, count = goal_chains(self._tables, chain)
        priorities = self._priorities.update(state.positions, goals, state.step)
        cols = world.free.shape[1]
        here = state.positions[:, 0] * cols + state.positions[:, 1]
        shift = self._shift(here, state.step)
        if shift is not None and shift < self.replan_every:
            paths = np.ascontiguousarray(self._paths[:, shift:])  # type: ignore[index]
        else:
            paths = self._replan(world, here, shift, priorities, flat_goals, slots, tails, count)
            self._paths, self._plan_step = paths, state.step
        nxt = np.stack([paths[:, 1] // cols, paths[:, 1] % cols], axis=1)
        actions = joint_action(world.free, state.positions, nxt) if state.active.all() else None
        if actions is None:
            self.stats["fallbacks"] += 1
            self._paths = None
            return self._pibt_action(state.positions, state.active, priorities, slots)
        return actions

    def _shift(self, here: np.ndarray, step: int) -> int | None:
        """Steps executed since the stored plan was made, if the agents stand where it put them (else None)."""
        if self._paths is None:
            return None
        s = step - self._plan_step
        if not 0 < s < self._paths.shape[1] or not np.array_equal(self._paths[:, s], here):
            return None
        return s

    def _replan(self, world, here, shift, priorities, goals, slots, tails, count) -> np.ndarray:
        """A new window plan: the better of a fresh PIBT rollout and the shifted old plan, then LNS."""
        lifelong = self._input.lifelong
        tables = self._tables.flat
        n, horizon = len(here), self.horizon
        fresh = np.zeros((n, horizon + 1), dtype=np.int64)
        fresh[:, 0] = here
        candidates = [fresh]
        if shift is not None:
            warm = np.empty_like(fresh)
            kept = horizon + 1 - shift
            warm[:, :kept] = self._paths[:, shift:]  # type: ignore[index]
            candidates.append(warm)
        best, best_cost = fresh, None
        costs, lower = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
        for plan in candidates:
            t_from = 0 if plan is fresh else horizon - shift
            pibt_rollout(
                world.free, self._moves, self._num_moves, tables, slots, goals, tails, count, lifelong, plan,
                t_from, priorities, self._rng, self._pibt_scratch, self._keys,
            )  # fmt: skip
            plan_costs(plan, tables, slots, goals, tails, count, lifelong, self._weight, costs, lower)
            total = int(costs.sum())
            if best_cost is None or total <= best_cost:
                best, best_cost = plan, total
        self.stats["warm_kept"] += best is not fresh
        plan_costs(best, tables, slots, goals, tails, count, lifelong, self._weight, costs, lower)
        fill_occupancy(best, self._occ)
        self._search(best, goals, slots, tails, count, costs, lower)
        self.stats["replans"] += 1
        return best

    def _search(self, paths, goals, slots, tails, count, costs, lower) -> None:
        """LNS over the window: `iterations` iterations, or fewer if the time budget runs out first."""
        args = (self._occ, self._nbr, self._tables.flat, slots, goals, tails, count, self._input.lifelong, self._weight)
        rest = (costs, lower, self._rng, self._astar, self._lns_work)
        size = min(self.neighbourhood, len(paths))
        if self.time_budget is None:
            self.stats["accepted"] += lns_iterations(self.iterations, size, paths, *args, *rest)
            return
        deadline = time.perf_counter() + self.time_budget
        done = 0
        while done < self.iterations and time.perf_counter() < deadline:
            chunk = min(CHUNK, self.iterations - done)
            self.stats["accepted"] += lns_iterations(chunk, size, paths, *args, *rest)
            done += chunk

    def _chain(self, source: Any, world, state, goals: np.ndarray) -> np.ndarray:
        """(n, chain, 2): each agent's current goal, then its next chain - 1 goals when future goals are on."""
        if not self.future_goals:
            return np.asarray(goals, dtype=np.int64)[:, None, :]
        more = self.chain - 1
        given = source.get("future_goals") if isinstance(source, Mapping) else None
        if given is not None and np.ndim(given) == 3 and np.shape(given)[:2] == (len(goals), more):
            future = np.asarray(given, dtype=np.int64)
        elif callable(getattr(source, "upcoming_goals", None)):
            future = source.upcoming_goals(more)
        elif world.goal_pool is not None and state.generators is not None:
            future = upcoming_goals(world.goal_pool, state.goals, state.generators, more)
        else:
            raise PolicyError(
                f"future_goals=True needs each agent's next {more} goals: act on the env (agent.act(env)) or on a "
                f"MAPF observation of MAPFEnv(..., future_goals={more}), or build the agent with future_goals=False"
            )
        return np.concatenate([np.asarray(goals, dtype=np.int64)[:, None, :], future], axis=1)

    def _pibt_action(self, positions, active, priorities, slots) -> np.ndarray:
        """PIBT's joint action toward the current goals (the fallback when a plan fails its check)."""
        action_keys(self._tables.tables, slots[:, 0], self._moves, self._num_moves, positions, active, self._keys)
        out = np.zeros(len(positions), dtype=np.int64)
        unfixed = np.zeros(len(positions), dtype=np.bool_)
        order = priority_order(priorities, active)
        pibt_step(
            self._free, NO_TABLES, self._moves, self._num_moves, positions, active, order, unfixed, self._rng,
            self._pibt_scratch, out, self._keys,
        )  # fmt: skip
        return out

    def _start_episode(self, world, goals: np.ndarray) -> None:
        self._rng = new_rng(self.seed)
        n = world.num_agents
        rows, cols = world.free.shape
        self._free = np.ascontiguousarray(world.free, dtype=np.bool_)
        kept = self._kept_tables
        if kept is None or len(kept.slot) != n or not np.array_equal(kept.free, self._free):
            kept = self._kept_tables = GoalDistanceCache(self._free, goals)
        self._tables: GoalDistanceCache = kept
        self._moves, self._num_moves = move_table(self._free)
        self._nbr = neighbour_table(self._free).astype(np.int64)
        self._pibt_scratch = make_pibt_scratch(rows, cols, n)
        self._keys = np.zeros((n, 5), dtype=np.float64)  # what PIBT sorts on: distance after each action
        self.horizon = self.window or auto_window(n)  # this episode's window
        self._occ = np.zeros((self.horizon + 1, rows * cols), dtype=np.int64)
        self._astar = make_astar_scratch(self.horizon, rows * cols, self.chain)
        self._lns_work = make_lns_work(n, rows * cols, self.horizon, max(1, min(self.neighbourhood, n)))
        self._priorities = ElapsedPriorities(n, self._rng)
        self._paths, self._plan_step = None, -1
