"""The MCTS planners: one compiled search over array trees, with the rollout, the leaf value and the prior
injected, and the paper's presets (`make_planner`). See docs/planners.md."""

from hybrid.config import NETWORK_PRESETS, PRESETS, SearchConfig
from hybrid.errors import ConfigError, EvaluatorError, HybridError, SearchInputError
from hybrid.guidance import NetworkEvaluator, NetworkRollout
from hybrid.parts import LeafBatch, PriorFn, RolloutValue, ValueFn
from hybrid.planner import Planner, make_planner
from hybrid.search import SearchResult, search
from hybrid.tree import Tree

__all__ = ["ConfigError", "EvaluatorError", "HybridError", "LeafBatch", "NETWORK_PRESETS", "NetworkEvaluator", "NetworkRollout", "PRESETS",
           "Planner", "PriorFn", "RolloutValue", "SearchConfig", "SearchInputError", "SearchResult", "Tree", "ValueFn", "make_planner", "search"]
