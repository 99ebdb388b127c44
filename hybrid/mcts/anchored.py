"""`AnchoredPlanner`: MCTS for classic MAPF that plays a LaCAM*+LNS plan and changes it only where that pays.

On the POGEMA benchmark our plain search loses to the planners it should beat (docs/benchmark.md): deciding
a few agents per step with short PIBT rollouts cannot find the coordinated detours a whole-episode plan
has. So the search is anchored on such a plan. At the episode's first decision `policies.LaCAMLNSPolicy`
(`anchor="lacam_lns"`) or `policies.LaCAMPolicy` (`"lacam"`) plans; then, at every step:

1. the agents whose plan reaches their goal later than their shortest path would (the *delayed* agents,
   most delayed first) get the tree's levels (`tree_agents` of them; none delayed: the plan is played, no
   search);
2. the MCTS search of the config (PIBT rollouts, PIBT's own priorities) proposes their moves;
3. the tree-decided agents whose move differs from the plan's are sent there and replanned around everyone
   else's remaining plan (`policies.plan_repair`, an exact space-time A*); the repaired plan replaces the old
   one only if its sum of costs is strictly lower. Failing that, each of those agents alone is tried with
   its most visited move off the plan.

The plan is played exactly under the soft rule, so an episode's sum of costs is the final plan's, never
above the anchor's: the search can only improve on `lacam_lns` (and so on LaCAM and PIBT). Under other
rules (sequential collisions, agents that leave at their goal) it plays the anchor's plan unchanged.
`last_anchor_info` counts, per episode, the searches, the repairs tried and kept, and the cost they saved.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from envs.grid_tables import goal_distances
from envs.rules import MOVES, NOTHING, SOFT
from envs.settings import EnvSettings
from hybrid.mcts.config import SearchConfig
from hybrid.mcts.planner import Planner
from policies.base import Continuity, EpisodeTracker
from policies.interface import AgentInput, AgentInterface
from policies.lacam import LaCAMLNSPolicy, LaCAMPolicy
from policies.lns import agent_cost, neighbour_table
from policies.plan_repair import repair_plan


class AnchoredPlanner(AgentInterface):
    """An MCTS `Planner` (config with `anchor` set) that improves, step by step, the anchor's plan (module docstring)."""

    def __init__(self, config: SearchConfig, name: str = "custom", settings: EnvSettings | None = None):
        if not isinstance(config, SearchConfig) or config.anchor is None:
            raise TypeError("AnchoredPlanner needs a hybrid.SearchConfig with anchor set")
        self.config = config
        self.name = name
        self._input = AgentInput(settings)
        self._episodes = EpisodeTracker()
        anchor = LaCAMLNSPolicy if config.anchor == "lacam_lns" else LaCAMPolicy
        self._anchor = anchor(seed=config.seed, settings=settings, order=config.anchor_order)
        # the repair judges the proposals exactly: the search's own check against PIBT has nothing to add
        self._search = Planner(config.replace(anchor=None, default_check_runs=0), name=name, settings=settings)
        self.reset()

    def reset(self) -> None:
        """Forget the episode: the anchor's plan, the search's state, the counts."""
        self._episodes.clear()
        self._input.reset()
        self._anchor.reset()
        self._search.reset()
        self._tables: tuple[Any, np.ndarray, np.ndarray, np.ndarray] | None = None
        self.last_anchor_info: dict[str, int] = {}

    def check_memory(self, num_agents: int) -> None:
        """The search's check (`Planner.check_memory`): a ConfigError now if its tree would not fit."""
        self._search.check_memory(num_agents)

    @property
    def last_result(self):
        """The last decision's `SearchResult` (None when the plan was played without a search)."""
        return self._search.last_result

    def act(self, source: Any) -> np.ndarray:
        """The joint action for the state an observation shows (or an env's current state)."""
        world, state = self._input.read(source)
        if self._episodes.observe(world, state.step) == Continuity.NEW_EPISODE:
            self._search.reset()
            self.last_anchor_info = dict.fromkeys(("searches", "tried", "kept", "saved"), 0)
        action = self._anchor.act(source)
        plan = self._anchor.plan_ahead()
        if plan is None or world.collision != SOFT or world.on_target != NOTHING:
            return action
        goals, dist, nbr = self._world_tables(world)
        cols = world.free.shape[1]
        here = state.positions[:, 0] * cols + state.positions[:, 1]
        delay = (
            np.array([agent_cost(plan, goals, i, False) for i in range(len(goals))]) - dist[np.arange(len(goals)), here]
        )
        delayed = np.flatnonzero(delay > 0)
        if len(delayed) == 0:
            self._search.last_result = None
            return action
        delayed = delayed[np.argsort(-delay[delayed], kind="stable")]
        rest = np.setdiff1d(np.flatnonzero(state.active), delayed)
        result = self._search.decide(world, state, agents=np.concatenate([delayed, rest]))
        self.last_anchor_info["searches"] += 1
        planned = plan[1] if len(plan) > 1 else plan[0]
        target = _cells_after(state.positions, result.action, cols)
        movers = np.flatnonzero(result.decided & (target != planned))
        horizon = world.max_episode_steps - state.step
        for agents, moves in _proposals(movers, result, state.positions, planned, cols):
            self.last_anchor_info["tried"] += 1
            cells = _cells_after(state.positions[agents], moves, cols)
            repair = repair_plan(plan, goals, dist, nbr, agents, cells, horizon)
            if repair is not None and repair.cost_after < repair.cost_before:
                self.last_anchor_info["kept"] += 1
                self.last_anchor_info["saved"] += repair.cost_before - repair.cost_after
                return self._anchor.adopt_plan(repair.cells)
        return action

    def _world_tables(self, world: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flat goal cells, (n, cells) goal distances and the neighbour table of `world` (kept per world)."""
        if self._tables is None or self._tables[0] is not world:
            cols = world.free.shape[1]
            goals = (world.goals[:, 0] * cols + world.goals[:, 1]).astype(np.int64)
            dist = goal_distances(world.free, world.goals).reshape(len(goals), -1).astype(np.int64)
            self._tables = (world, goals, np.ascontiguousarray(dist), neighbour_table(world.free))
        return self._tables[1], self._tables[2], self._tables[3]

    def __repr__(self) -> str:
        return f"AnchoredPlanner({self.name!r}, {self.config})"


def _cells_after(positions: np.ndarray, actions: np.ndarray, cols: int) -> np.ndarray:
    """Flat cells the agents at `positions` aim at with `actions` (the tree offers only valid moves)."""
    target = positions + MOVES[actions]
    return (target[:, 0] * cols + target[:, 1]).astype(np.int64)


def _proposals(movers: np.ndarray, result: Any, positions: np.ndarray, planned: np.ndarray, cols: int):
    """(agents, actions) to try, best first: the tree's joint proposal, then each decided agent alone with its
    most visited move off the plan."""
    if len(movers):
        yield movers, result.action[movers]
    for i in np.flatnonzero(result.decided):
        visits = result.visit_counts[i]
        for a in np.argsort(-visits, kind="stable"):
            if visits[a] == 0:
                break
            cell = _cells_after(positions[i : i + 1], np.array([a]), cols)[0]
            if cell != planned[i]:
                if len(movers) != 1 or movers[0] != i or a != result.action[i]:
                    yield np.array([i]), np.array([a], dtype=np.int64)
                break
