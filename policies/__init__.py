"""Per-step action choosers with no search tree: random, the paper's A* baseline, PIBT, BFS distance tables.

Every policy follows `Policy`: `act(env)` gives the (n,) int64 joint action for the env's current
state (reading only `env.world` and `env.get_state()`), `reset()` clears per-episode memory.
"""

from policies.astar import AStarPolicy
from policies.base import Policy, PolicyError
from policies.distances import UNREACHABLE, distance_tables, goal_distances
from policies.pibt import PIBTPolicy
from policies.random_policy import RandomPolicy

__all__ = ["AStarPolicy", "PIBTPolicy", "Policy", "PolicyError", "RandomPolicy", "UNREACHABLE",
           "distance_tables", "goal_distances"]

# Other modules' exports follow (one import line each, extending __all__).
