"""POGEMA 1.4.0's random maps and agent placement, reimplemented draw for draw.

POGEMA builds a task in two steps, each from its own `numpy.random.default_rng(seed)`:

1. obstacles: one binomial draw per cell, `rng.binomial(1, density, (size, size))` (1 = blocked);
2. placement: the free cells, listed row by row, are shuffled (`rng.shuffle`) and visited in that
   order. Each free 4-connected component has a budget of its size. A visited cell whose component
   has agents still waiting for a goal becomes the goal of the one placed last (a last-in first-out
   stack); otherwise, while fewer than `num_agents` starts exist and the component's budget is at
   least 2, it becomes a new start and the budget drops by 2 (one cell for the start, one reserved
   for its goal). A visited cell is used up either way.

So start and goal always share a component, and placement fails exactly when the components hold
fewer than `num_agents` agents (`sum(size // 2)`): POGEMA then retries 10 times, which changes
nothing for a fixed seed, and raises `OverflowError`; we raise `ScenarioError` instead.

A map whose text has POGEMA's special cells (`@` start only, `$` goal only, `!` neither; see
`envs.grid`) lists its possible starts and goals, and POGEMA places from those lists instead
(`generator.generate_from_possible_positions`): one `default_rng(seed)` shuffles the list of
possible starts, then the list of possible goals, and agent i gets the i-th of each. Components are
not looked at, so a start and a goal may lie apart (our `Scenario` then refuses the unreachable goal),
and one agent's start may be another's goal, or its own. With fewer possible starts or goals than
agents POGEMA raises `OverflowError`; so do we, as `ScenarioError`. If either list is empty POGEMA
falls back to the component placement above, and so do we.

In both placements the first k agents of an n-agent run are exactly the k-agent run.

POGEMA's `x` is our row and its `y` our column; its artificial border (padding of width
`obs_radius` around the map, drawn from a third generator) is not part of the map and is left out.
"""

from __future__ import annotations

import numbers
import sys

import numpy as np

from envs.errors import ScenarioError
from envs.grid import Grid, connected_components
from envs.scenario import Scenario

DEFAULT_SIZE = 16
DEFAULT_DENSITY = 0.3
DEFAULT_NUM_AGENTS = 16
DEFAULT_SEED = 0


MAX_SIZE = 4096  # POGEMA's bound on size
MAX_SEED = sys.maxsize - 1  # POGEMA's bound on seed


def _check_int(value: object, what: str, minimum: int, maximum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ScenarioError(f"{what} must be an integer, got {value!r}")
    value = int(value)
    if value < minimum:
        raise ScenarioError(f"{what} must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ScenarioError(f"{what} must be <= {maximum}, got {value}")
    return int(value)


def _check_density(density: object) -> float:
    if isinstance(density, bool) or not isinstance(density, numbers.Real):
        raise ScenarioError(f"density must be a number in [0, 1), got {density!r}")
    if not 0.0 <= float(density) < 1.0:
        raise ScenarioError(f"density must be in [0, 1), got {density}")
    return float(density)


def pogema_obstacles(size: int, density: float, seed: int) -> np.ndarray:
    """POGEMA's random map: a (size, size) int array, 1 where blocked, from `default_rng(seed)`."""
    size = _check_int(size, "size", 2, MAX_SIZE)
    density = _check_density(density)
    seed = _check_int(seed, "seed", 0, MAX_SEED)
    return np.random.default_rng(seed).binomial(1, density, (size, size)).astype(np.int64)


def max_placeable_agents(free: np.ndarray) -> int:
    """How many agents POGEMA's placement can fit: `size // 2` summed over the free components."""
    labels = connected_components(np.asarray(free, dtype=bool))
    sizes = np.bincount(labels[labels >= 0].ravel())
    return int((sizes // 2).sum())


def pogema_placement(
    free: np.ndarray, num_agents: int, seed: int
) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """POGEMA's placement of `num_agents` starts and goals on the True cells of `free`, as (row, col) lists.

    Raises `ScenarioError` where POGEMA raises `OverflowError` (the components hold too few agents).
    """
    free = np.asarray(free, dtype=bool)
    num_agents = _check_int(num_agents, "num_agents", 1)
    seed = _check_int(seed, "seed", 0, MAX_SEED)
    labels = connected_components(free)
    budget = np.bincount(labels[labels >= 0].ravel(), minlength=1).tolist()
    cells = [(int(r), int(c)) for r, c in zip(*np.nonzero(free))]  # row-major, like POGEMA's list
    # Shuffling a list and shuffling an index array of the same length draw the same permutation.
    order = np.random.default_rng(seed).permutation(len(cells)).tolist()

    starts: list[tuple[int, int]] = []
    goals: list[tuple[int, int] | None] = [None] * num_agents
    open_requests: list[list[int]] = [[] for _ in budget]  # per component: agents still without a goal
    answered = 0
    for index in order:
        cell = cells[index]
        component = labels[cell]
        if open_requests[component]:
            goals[open_requests[component].pop()] = cell
            answered += 1
            continue
        if len(starts) >= num_agents:
            if answered >= num_agents:
                break
            continue
        if budget[component] >= 2:
            budget[component] -= 2
            open_requests[component].append(len(starts))
            starts.append(cell)

    if len(starts) < num_agents:
        raise ScenarioError(
            f"cannot place {num_agents} agents: each needs a start and a goal in one free component, and "
            f"this map's components hold at most {len(starts)} (POGEMA raises OverflowError here); "
            f"lower num_agents or density, or use a larger map"
        )
    assert all(goal is not None for goal in goals), "every start placed gets its goal"
    return starts, goals  # type: ignore[return-value]


def pogema_possible_placement(
    possible_starts: np.ndarray, possible_goals: np.ndarray, num_agents: int, seed: int
) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """POGEMA's placement from lists of possible starts and goals (`generate_from_possible_positions`).

    `default_rng(seed)` shuffles the starts, then the goals; agent i gets the i-th of each. Raises
    `ScenarioError` where POGEMA raises `OverflowError` (a list shorter than `num_agents`).
    """
    num_agents = _check_int(num_agents, "num_agents", 1)
    seed = _check_int(seed, "seed", 0, MAX_SEED)
    starts_pool = [(int(r), int(c)) for r, c in np.asarray(possible_starts).reshape(-1, 2)]
    goals_pool = [(int(r), int(c)) for r, c in np.asarray(possible_goals).reshape(-1, 2)]
    if len(starts_pool) < num_agents or len(goals_pool) < num_agents:
        raise ScenarioError(
            f"cannot place {num_agents} agents: the map has {len(starts_pool)} possible starts and "
            f"{len(goals_pool)} possible goals (POGEMA raises OverflowError here); lower num_agents"
        )
    start_order, goal_order = _shuffled_orders(len(starts_pool), len(goals_pool), seed)
    return [starts_pool[i] for i in start_order[:num_agents]], [goals_pool[i] for i in goal_order[:num_agents]]


def pogema_cell_orders(
    possible_starts: np.ndarray, possible_goals: np.ndarray, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """((k, 2), (m, 2)) int64: the possible starts and goals in the order POGEMA's placement leaves its lists (it
    shuffles them in place, `generate_from_possible_positions`): agent i gets the i-th of each, and
    `PogemaLifeLong` draws restricted next goals from the shuffled goal list. (A second `reset()` of one POGEMA
    env shuffles them again; the benchmark's instances are the first reset's.)"""
    starts = np.asarray(possible_starts, dtype=np.int64).reshape(-1, 2)
    goals = np.asarray(possible_goals, dtype=np.int64).reshape(-1, 2)
    start_order, goal_order = _shuffled_orders(len(starts), len(goals), seed)
    return starts[start_order], goals[goal_order]


def pogema_goal_order(possible_starts: np.ndarray, possible_goals: np.ndarray, seed: int) -> np.ndarray:
    """(m, 2) int64: the possible goals in POGEMA's shuffled order (`pogema_cell_orders`), which the lifelong
    mode draws restricted next goals from."""
    return pogema_cell_orders(possible_starts, possible_goals, seed)[1]


def _shuffled_orders(num_starts: int, num_goals: int, seed: int) -> tuple[list[int], list[int]]:
    """The orders `default_rng(seed)` shuffles the lists of possible starts, then goals, into (POGEMA's).

    As in pogema_placement: a permutation of indices draws what shuffling the list would.
    """
    rng = np.random.default_rng(seed)
    return rng.permutation(num_starts).tolist(), rng.permutation(num_goals).tolist()


def pogema_grid_placement(
    grid: Grid, num_agents: int, seed: int
) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """POGEMA's placement on `grid`: from its possible cells when it lists both (non-empty), else by components."""
    starts, goals = grid.possible_starts, grid.possible_goals
    if starts is not None and goals is not None and len(starts) and len(goals):
        return pogema_possible_placement(starts, goals, num_agents, seed)
    return pogema_placement(grid.free, num_agents, seed)


def pogema_scenario(
    *,
    size: int | None = None,
    density: float | None = None,
    num_agents: int = DEFAULT_NUM_AGENTS,
    seed: int = DEFAULT_SEED,
    grid: Grid | None = None,
    name: str | None = None,
) -> Scenario:
    """The scenario POGEMA 1.4.0 builds for `GridConfig(size=, density=, num_agents=, seed=)`.

    Without `grid`: a random `size` x `size` map at obstacle `density` (defaults 16 and 0.3, the paper's
    cooperative setting) and POGEMA's placement, both from `seed`. With `grid`: POGEMA's placement on
    that map, as `GridConfig(map=grid.to_string(), num_agents=, seed=)` does (`size` and `density`
    must then be left out): from the grid's possible starts and goals where its text had POGEMA's
    special cells (`@`, `$`, `!`), else over its free components. Agent order is POGEMA's. Raises
    `ScenarioError` on bad arguments or when the agents do not fit (POGEMA's `OverflowError`), and
    when a restricted placement puts a goal out of its start's reach.
    """
    num_agents = _check_int(num_agents, "num_agents", 1)
    seed = _check_int(seed, "seed", 0, MAX_SEED)
    if grid is not None:
        if size is not None or density is not None:
            raise ScenarioError(
                "pass either grid= or size=/density=, not both: a given map has its own size and density"
            )
        if not isinstance(grid, Grid):
            raise ScenarioError(f"grid must be an envs.Grid, got {type(grid).__name__}")
        starts, goals = pogema_grid_placement(grid, num_agents, seed)
        label = name if name is not None else f"{grid.name or 'map'} (pogema placement, seed {seed})"
        return Scenario(grid, np.asarray(starts, dtype=np.int64), np.asarray(goals, dtype=np.int64), name=label)
    size = DEFAULT_SIZE if size is None else size
    density = DEFAULT_DENSITY if density is None else density
    obstacles = pogema_obstacles(size, density, seed)
    map_grid = Grid.from_obstacles(obstacles, name=f"pogema-{size}x{size}-d{density:g}-s{seed}")
    starts, goals = pogema_placement(map_grid.free, num_agents, seed)
    label = (
        name if name is not None else f"pogema(size={size}, density={density:g}, num_agents={num_agents}, seed={seed})"
    )
    return Scenario(map_grid, np.asarray(starts, dtype=np.int64), np.asarray(goals, dtype=np.int64), name=label)
