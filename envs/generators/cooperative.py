"""The paper's cooperative maps: POGEMA random maps ranked by how much the agents' shortest paths are forced together.

The measure (`bottleneck_pairs`) does not depend on which of several shortest paths an agent would take:

- agent i's shortest-path cells are those c with `dist(s_i, c) + dist(c, g_i) == dist(s_i, g_i)`
  (4-connected BFS on the map, other agents ignored: `envs.grid_tables.distance_tables`);
- grouped by `dist(s_i, c)` into layers 0..d_i, every shortest path visits exactly one cell of each
  layer, so a cell alone in its layer lies on *every* shortest path: a *forced* cell of agent i
  (its start and goal always are; so is every cell of a one-cell-wide passage it must take);
- the score of a scenario is the number of agent pairs i < j whose forced cells share a cell.

A pair counts once however long its shared stretch is, so the score measures congestion (how many
pairs must meet in a narrow passage), not path length. Maps are ranked by score, highest first,
ties broken by the smaller seed.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from envs.errors import ScenarioError
from envs.generators.pogema import pogema_scenario
from envs.grid import Grid, connected_components
from envs.grid_tables import UNREACHABLE, distance_tables
from envs.scenario import Scenario

COOPERATIVE_SIZE = 16
COOPERATIVE_DENSITY = 0.3
COOPERATIVE_AGENTS = 16
COOPERATIVE_SEEDS = range(0, 2000)  # POGEMA seeds looked at (kept clear of training: envs.suites.SUITE_SEEDS)
COOPERATIVE_KEEP = 100
COOPERATIVE_MIN_COMPONENT = 5  # free components smaller than this, holding no agent, are filled


def shortest_path_lengths(scenario: Scenario) -> np.ndarray:
    """Each agent's BFS distance from start to goal on the map, agents ignored: an (n,) int64 array."""
    dist = distance_tables(scenario.grid.free, scenario.starts)
    return dist[np.arange(scenario.num_agents), scenario.goals[:, 0], scenario.goals[:, 1]]


def forced_cells(scenario: Scenario) -> np.ndarray:
    """(n, rows, cols) bool: True where a cell lies on every shortest path of that agent."""
    n = scenario.num_agents
    both = distance_tables(scenario.grid.free, np.concatenate([scenario.starts, scenario.goals]))
    from_start, from_goal = both[:n], both[n:]
    length = from_start[np.arange(n), scenario.goals[:, 0], scenario.goals[:, 1]]  # finite: Scenario checks it
    on_path = (from_start < UNREACHABLE) & (from_start + from_goal == length[:, None, None])
    agent, row, col = np.nonzero(on_path)
    layer = from_start[agent, row, col]
    width = int(length.max()) + 1
    per_layer = np.bincount(agent * width + layer, minlength=n * width)
    forced = np.zeros_like(on_path)
    alone = per_layer[agent * width + layer] == 1
    forced[agent[alone], row[alone], col[alone]] = True
    return forced


def bottleneck_pairs(scenario: Scenario) -> int:
    """The ranking measure: how many agent pairs i < j share a cell forced on both (see the module doc)."""
    forced = forced_cells(scenario).reshape(scenario.num_agents, -1).astype(np.int64)
    shared = (forced @ forced.T) > 0
    return int(np.triu(shared, k=1).sum())


def fill_small_components(grid: Grid, min_size: int, keep: Iterable[Sequence[int]] = ()) -> Grid:
    """`grid` with every free component of fewer than `min_size` cells blocked, except those holding a `keep` cell."""
    if isinstance(min_size, bool) or not isinstance(min_size, int) or min_size < 1:
        raise ScenarioError(f"min_size must be a positive integer, got {min_size!r}")
    labels = connected_components(grid.free)
    sizes = np.bincount(labels[labels >= 0].ravel(), minlength=1)
    kept = np.zeros(len(sizes), dtype=bool)
    for r, c in keep:
        if not grid.in_bounds(r, c):
            raise ScenarioError(f"keep cell ({r}, {c}) is off the {grid.rows}x{grid.cols} grid")
        if labels[r, c] >= 0:
            kept[labels[r, c]] = True
    small = (sizes < min_size) & ~kept
    fill = (labels >= 0) & small[np.maximum(labels, 0)]
    return Grid(grid.free & ~fill, name=grid.name)


def fill_empty_small_components(scenario: Scenario, min_size: int = COOPERATIVE_MIN_COMPONENT) -> Scenario:
    """`scenario` with its agent-free components smaller than `min_size` cells turned into obstacles."""
    keep = np.concatenate([scenario.starts, scenario.goals]).tolist()
    grid = fill_small_components(scenario.grid, min_size, keep=keep)
    return Scenario(grid, scenario.starts, scenario.goals, name=scenario.name)


def cooperative_candidate(seed: int) -> Scenario:
    """The unfilled POGEMA scenario the cooperative selection scores for `seed` (16x16, density 0.3, 16 agents)."""
    return pogema_scenario(size=COOPERATIVE_SIZE, density=COOPERATIVE_DENSITY, num_agents=COOPERATIVE_AGENTS, seed=seed)


def cooperative_scenario(seed: int, name: str = "") -> Scenario:
    """The cooperative-suite scenario made from `seed`: the candidate with small empty components filled."""
    filled = fill_empty_small_components(cooperative_candidate(seed))
    return Scenario(filled.grid, filled.starts, filled.goals, name=name or filled.name)


def rank_cooperative(seeds: Iterable[int] = COOPERATIVE_SEEDS, progress: bool = False) -> list[tuple[int, int]]:
    """(seed, score) for every seed, hardest first: score descending, then seed ascending."""
    seeds = list(seeds)
    if progress:
        from tqdm import tqdm

        seeds_iter: Iterable[int] = tqdm(seeds, desc="scoring cooperative candidates", unit="map")
    else:
        seeds_iter = seeds
    scored = [(seed, bottleneck_pairs(cooperative_candidate(seed))) for seed in seeds_iter]
    return sorted(scored, key=lambda item: (-item[1], item[0]))
