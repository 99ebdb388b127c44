"""Action choosers with no search tree: random, the paper's A* baseline, PIBT, and LaCAM (a whole plan, searched
once, optionally shortened by LNS, and played step by step), `windowed` (a rolling-horizon plan for lifelong MAPF),
the learned linear rollout policy; re-exports envs.grid_tables' BFS distance tables.

Every policy follows `Policy`: `act(env)` gives the (n,) int64 joint action for the env's current
state (reading only `env.world` and `env.get_state()`), `reset()` clears per-episode memory.
"""

from envs.grid_tables import UNREACHABLE, distance_tables, goal_distances  # grid facts, defined in envs
from policies.astar import AStarPolicy
from policies.base import Policy, PolicyError
from policies.decentralized import DecentralizedAgent, DecentralizedGreedy
from policies.lacam import LaCAMLNSPolicy, LaCAMPolicy, LaCAMResult, lacam_search
from policies.linear_policy import LinearPolicy, load_linear, save_linear
from policies.lns import LNSResult, refine_plan
from policies.pibt import PIBTPolicy
from policies.random_policy import RandomPolicy
from policies.windowed import WindowedPolicy

__all__ = [
    "AStarPolicy",
    "DecentralizedAgent",
    "DecentralizedGreedy",
    "LaCAMLNSPolicy",
    "LaCAMPolicy",
    "LNSResult",
    "LinearPolicy",
    "LaCAMResult",
    "PIBTPolicy",
    "Policy",
    "PolicyError",
    "RandomPolicy",
    "WindowedPolicy",
    "UNREACHABLE",
    "distance_tables",
    "goal_distances",
    "lacam_search",
    "load_linear",
    "save_linear",
    "refine_plan",
]

# The learning pieces need torch, an optional extra: imported on first use, with a clear error without it.
_LEARN_EXPORTS = {
    "LearnedPolicy": "policies.learned",
    "PolicyValueNet": "policies.network",
    "NetConfig": "policies.network",
    "save_checkpoint": "policies.network",
    "load_checkpoint": "policies.network",
    "CheckpointError": "policies.network",
}


def __getattr__(name: str):
    module = _LEARN_EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'policies' has no attribute {name!r}")
    import importlib

    try:
        value = getattr(importlib.import_module(module), name)
    except ImportError as exc:
        raise ImportError(
            f"policies.{name} needs torch, an optional extra: pip install mapf-hybrid[learn] ({exc})"
        ) from exc
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LEARN_EXPORTS))
