"""MCTS for lifelong MAPF (`lifelong_mamcts`, issue 26): a tree over the agents that matter most, on PIBT."""

from hybrid.mcts.lifelong.agent import LifelongMAMCTS, pick_tree_agents

__all__ = ["LifelongMAMCTS", "pick_tree_agents"]
