"""Maze maps from DeepMind's labmaze (optional extra `maze`), with the paper's parameters.

`labmaze.RandomMaze` takes every parameter the paper lists except `min_component_size`, which no
labmaze API has; we apply it ourselves after conversion: free components smaller than 4 cells are
blocked (labmaze's mazes are connected, so on the paper's settings this changes nothing).

labmaze's text: `*` is a wall; ` ` a free cell; `H` and `I` are doors (free); `P` (spawn) and `G`
(object) appear only if spawns or objects per room are asked for (free). Everything but `*` is free.
The maze keeps labmaze's outer wall, so a 15x15 maze is 15x15 with a 13x13 inside.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from envs.errors import GridError
from envs.generators.cooperative import fill_small_components
from envs.generators.pogema import pogema_scenario
from envs.grid import Grid
from envs.scenario import Scenario

WALL_CHAR = "*"
INSTALL_HINT = "pip install mapf-hybrid[maze]"

# The paper's labmaze settings (Experimental Setup, "Maps"), as labmaze.RandomMaze's keyword arguments.
PAPER_MAZE_PARAMS: Mapping[str, Any] = MappingProxyType(
    {
        "height": 15,
        "width": 15,
        "max_rooms": 30,
        "room_min_size": 5,
        "room_max_size": 5,
        "has_doors": True,
        "simplify": False,
        "retry_count": 1000,
        "extra_connection_probability": 0.0,
    }
)
PAPER_MIN_COMPONENT_SIZE = 4


def grid_from_labmaze_text(text: str, name: str = "") -> Grid:
    """A labmaze entity layer (newline-separated rows) as a Grid: `*` blocked, every other character free."""
    rows = [line for line in str(text).split("\n") if line != ""]
    if not rows:
        raise GridError(f"{name or 'labmaze text'}: the maze is empty")
    width = len(rows[0])
    for r, line in enumerate(rows):
        if len(line) != width:
            raise GridError(f"{name or 'labmaze text'}: ragged rows: row {r} has {len(line)} cells, row 0 has {width}")
    free = np.array([[ch != WALL_CHAR for ch in line] for line in rows], dtype=bool)
    return Grid(free, name=name)


def _import_labmaze() -> Any:
    try:
        import labmaze
    except ImportError as exc:
        raise ImportError(f"labmaze mazes need the optional labmaze package: {INSTALL_HINT}") from exc
    return labmaze


def labmaze_text(seed: int, **params: Any) -> str:
    """labmaze's entity layer for `random_seed=seed` and the paper's parameters (overridable by `params`)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**31:
        raise GridError(f"a labmaze seed must be an integer in [0, 2**31), got {seed!r}")
    labmaze = _import_labmaze()
    unknown = (
        set(params)
        - set(PAPER_MAZE_PARAMS)
        - {"max_variations", "spawns_per_room", "objects_per_room", "spawn_token", "object_token"}
    )
    if unknown:
        raise GridError(f"unknown labmaze parameters {sorted(unknown)}; known: {sorted(PAPER_MAZE_PARAMS)}")
    maze = labmaze.RandomMaze(**{**PAPER_MAZE_PARAMS, **params}, random_seed=int(seed))
    return str(maze.entity_layer)


def labmaze_grid(seed: int, min_component_size: int = PAPER_MIN_COMPONENT_SIZE, **params: Any) -> Grid:
    """A labmaze maze as a Grid, free components smaller than `min_component_size` blocked."""
    grid = grid_from_labmaze_text(labmaze_text(seed, **params), name=f"labmaze-seed{seed}")
    return fill_small_components(grid, min_component_size)


def labmaze_scenario(
    seed: int, num_agents: int = 16, placement_seed: int | None = None, name: str = "", **params: Any
) -> Scenario:
    """POGEMA's placement of `num_agents` on the labmaze maze of `seed` (placement seed defaults to `seed`)."""
    grid = labmaze_grid(seed, **params)
    placement_seed = seed if placement_seed is None else placement_seed
    return pogema_scenario(grid=grid, num_agents=num_agents, seed=placement_seed, name=name or grid.name)
