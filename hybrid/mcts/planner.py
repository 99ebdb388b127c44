"""`Planner`: a search config bound to the state it keeps between decisions, with the act(env)/reset() shape.

Between two decisions of one episode a planner keeps its generator, the subgoal tracker (updated
from the env's positions at every decision), the "pibt" policy's priority order (drawn at the
episode's first decision) and, with `reuse_tree`, the subtree under the joint action it chose.
Episodes are told apart as the tree-free policies do (`policies.base.EpisodeTracker`): step 0 or
another scenario starts a new one, which re-seeds the generator, so an episode's actions depend
only on the seed and on the env (not on the episodes played before); a state that does not follow
the last one (a restored snapshot) restarts the subgoal tracker and drops the kept tree.
"""

from __future__ import annotations

import numpy as np

from envs.random import new_rng, shuffle
from envs.settings import EnvSettings
from hybrid.mcts.config import SearchConfig
from hybrid.mcts.search import SearchResult, check_tree_memory, search
from hybrid.mcts.tree import AGENTS_TREE, NO_NODE, TREE_KINDS, reroot
from policies.base import Continuity, EpisodeTracker
from policies.interface import AgentInput, AgentInterface
from policies.pibt import ElapsedPriorities, priority_order
from policies.subgoals import SubgoalTracker


class Planner(AgentInterface):
    """MCTS planner: `act(observation)` (or `act(env)`) returns one joint action (n,) int64 for the current state."""

    def __init__(self, config: SearchConfig, name: str = "custom", settings: EnvSettings | None = None):
        if not isinstance(config, SearchConfig):
            raise TypeError(f"config must be a hybrid.SearchConfig, got {type(config).__name__}")
        self.config = config
        self.name = name
        self._input = AgentInput(settings)
        self._episodes = EpisodeTracker()
        self.reset()

    def reset(self) -> None:
        """Forget everything: generator back to the seed, no tracker, no tree, no last result."""
        self._episodes.clear()
        self._input.reset()
        self._rng = new_rng(self.config.seed)
        self._tracker: SubgoalTracker | None = None
        self._ranking: np.ndarray | None = None
        self._priorities: ElapsedPriorities | None = None
        self.last_result: SearchResult | None = None

    def act(self, source) -> np.ndarray:
        """The joint action for the state an observation shows (or an env's current state)."""
        world, state = self._input.read(source)
        return self.decide(world, state).action.copy()

    def decide(self, world, state, agents: np.ndarray | None = None) -> SearchResult:
        """Search from `state` of `world` (an env's World and EnvState); `agents`: the tree's level order (the
        config's `agent_order` if None). For callers that read their input themselves (hybrid.mcts.anchored)."""
        seen = self._episodes.observe(world, state.step)
        if seen == Continuity.NEW_EPISODE or self._tracker is None:
            self._rng = new_rng(self.config.seed)  # an episode depends on the seed only, as the policies' do
            self._tracker = SubgoalTracker(world.free, world.goals)
            self._tracker.reset(state.positions)
            self._priorities = None
            if self.config.pibt_priorities == "elapsed":
                self._priorities = ElapsedPriorities(world.num_agents, self._rng)
            else:
                self._ranking = _permutation(world.num_agents, self._rng)
            self.last_result = None
        elif seen == Continuity.NEXT_STEP:
            self._tracker.update(state.positions, state.active)
        elif seen == Continuity.JUMP:
            self._tracker.reset(state.positions)
        if self._priorities is not None:  # pibt_priorities "elapsed": PIBT's priorities now, for the whole search
            everyone = np.ones(world.num_agents, dtype=np.bool_)
            self._ranking = priority_order(self._priorities.update(state.positions, world.goals, state.step), everyone)
        reuse = self.config.reuse_tree and seen == Continuity.NEXT_STEP
        tree = self._reusable_tree(state) if reuse else None
        result = search(
            world,
            state,
            self.config,
            self._rng,
            subgoals=self._tracker.subgoals,
            agents=agents if tree is None else None,
            tree=tree,
            pibt_ranking=self._ranking,
        )
        self.last_result = result
        return result

    def check_memory(self, num_agents: int) -> None:
        """A ConfigError now if a decision for `num_agents` agents would reserve more tree than this machine holds."""
        check_tree_memory(self.config, TREE_KINDS[self.config.tree], num_agents, num_agents)

    def _reusable_tree(self, state):
        """The last tree rerooted at the chosen joint action's node, when that is still meaningful."""
        last = self.last_result
        if last is None or last.next_root == NO_NODE:
            return None
        levels = np.concatenate([last.tree.agents, last.tree.followers])
        if last.tree.kind == AGENTS_TREE and not np.array_equal(np.flatnonzero(state.active), np.sort(levels)):
            return None  # an agent finished: the levels no longer match the active agents
        return reroot(last.tree, last.next_root, extra_capacity=self.config.iterations, max_keep=self.config.iterations)

    def __repr__(self) -> str:
        return f"Planner({self.name!r}, {self.config})"


def _permutation(n: int, rng: np.ndarray) -> np.ndarray:
    """A uniformly random order of 0..n-1 drawn from the planner's generator."""
    order = np.arange(n, dtype=np.int64)
    shuffle(order, n, rng)
    return order
