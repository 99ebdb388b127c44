"""The MCTS planners and their evaluation.

- `hybrid.mcts`: one compiled search over array trees, with the rollout, the leaf value and the prior
  injected, and the paper's presets (`make_planner`). See docs/planners.md.
- `hybrid.eval`: the algorithm registry (`make_agent(name, seed=0, settings=None)` builds any of
  `mapf-hybrid algos`), episode runs, tables and the `mapf-hybrid` CLI. See docs/evaluation.md and,
  for the agents' interface, docs/agents.md.
"""

from hybrid.errors import ConfigError, EvaluatorError, HybridError, SearchInputError
from hybrid.eval.agents import algorithm_names, make_agent
from hybrid.mcts.config import NETWORK_PRESETS, PRESETS, SearchConfig
from hybrid.mcts.guidance import NetworkEvaluator, NetworkRollout
from hybrid.mcts.parts import LeafBatch, PriorFn, RolloutValue, ValueFn
from hybrid.mcts.planner import Planner
from hybrid.mcts.presets import make_planner
from hybrid.mcts.search import SearchResult, search
from hybrid.mcts.tree import Tree

__all__ = [
    "ConfigError",
    "EvaluatorError",
    "HybridError",
    "LeafBatch",
    "NETWORK_PRESETS",
    "NetworkEvaluator",
    "NetworkRollout",
    "PRESETS",
    "Planner",
    "PriorFn",
    "RolloutValue",
    "SearchConfig",
    "SearchInputError",
    "SearchResult",
    "Tree",
    "ValueFn",
    "algorithm_names",
    "make_agent",
    "make_planner",
    "search",
]
