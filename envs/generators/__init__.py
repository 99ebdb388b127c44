"""Scenario generators: POGEMA's random maps and placement, labmaze mazes, and the paper's cooperative selection."""

from envs.generators.cooperative import (
    bottleneck_pairs,
    cooperative_scenario,
    fill_empty_small_components,
    fill_small_components,
    forced_cells,
    rank_cooperative,
    shortest_path_lengths,
)
from envs.generators.labmaze_maps import PAPER_MAZE_PARAMS, grid_from_labmaze_text, labmaze_grid, labmaze_scenario
from envs.generators.mazes import maze_grid
from envs.generators.pogema import (
    max_placeable_agents,
    pogema_cell_orders,
    pogema_goal_order,
    pogema_grid_placement,
    pogema_obstacles,
    pogema_placement,
    pogema_possible_placement,
    pogema_scenario,
)
from envs.generators.warehouse import warehouse_grid

__all__ = [
    "PAPER_MAZE_PARAMS",
    "bottleneck_pairs",
    "cooperative_scenario",
    "fill_empty_small_components",
    "fill_small_components",
    "forced_cells",
    "grid_from_labmaze_text",
    "labmaze_grid",
    "labmaze_scenario",
    "max_placeable_agents",
    "maze_grid",
    "pogema_grid_placement",
    "pogema_obstacles",
    "pogema_placement",
    "pogema_cell_orders",
    "pogema_goal_order",
    "pogema_possible_placement",
    "pogema_scenario",
    "rank_cooperative",
    "warehouse_grid",
    "shortest_path_lengths",
]
