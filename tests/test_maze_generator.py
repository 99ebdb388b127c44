"""envs.generators.mazes: deterministic given the seed, walls on the lattice only, every free cell reachable, the
density reached where the lattice allows it, bad arguments refused in one line."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.errors import GridError
from envs.generators import maze_grid
from envs.generators.mazes import STARTS_PER_POST
from envs.grid import connected_components

odd_sides = st.integers(1, 12).map(lambda k: 2 * k + 1)
params = st.fixed_dictionaries(
    {
        "rows": odd_sides,
        "cols": odd_sides,
        "density": st.floats(0, 1),
        "wall_length": st.integers(0, 10),
        "go_straight": st.floats(0, 1),
        "seed": st.integers(0, 2**40),
    }
)


@settings(max_examples=150, deadline=None)
@given(params)
def test_every_free_cell_is_reachable_and_walls_lie_on_the_lattice(p: dict) -> None:
    grid = maze_grid(**p)
    free = grid.free
    assert free.shape == (p["rows"], p["cols"])
    labels = connected_components(free)
    assert free.any() and set(np.unique(labels[free]).tolist()) == {0}, "one component"
    rows, cols = np.indices(free.shape)
    assert free[(rows % 2 == 0) & (cols % 2 == 0)].all(), "cells of even row and column are never walls"


@settings(max_examples=60, deadline=None)
@given(params)
def test_the_same_seed_gives_the_same_maze(p: dict) -> None:
    assert maze_grid(**p) == maze_grid(**p)
    np.testing.assert_array_equal(maze_grid(**p).free, maze_grid(**p).free)


def test_other_seeds_give_other_mazes() -> None:
    mazes = {maze_grid(21, 19, density=0.3, wall_length=4, go_straight=0.8, seed=s).to_string() for s in range(20)}
    assert len(mazes) == 20


@pytest.mark.parametrize("density", [0.0, 0.1, 0.2, 0.3, 0.4])
def test_the_walls_grow_to_the_density(density: float) -> None:
    for seed in range(10):
        grid = maze_grid(21, 21, density=density, wall_length=3, go_straight=0.8, seed=seed)
        blocked = int((~grid.free).sum())
        assert round(density * 441) <= blocked < round(density * 441) + 0.05 * 441


def test_a_density_past_what_a_tree_of_walls_holds_stops_short() -> None:
    # a tree of walls over the (10 x 10) posts and the border has at most 100 posts and 100 segments: 200 cells
    grid = maze_grid(21, 21, density=0.9, wall_length=8, go_straight=0.8, seed=1)
    assert (~grid.free).sum() <= 200 and STARTS_PER_POST >= 1


def test_straighter_walks_make_longer_straight_walls() -> None:
    def straight_runs(go_straight: float) -> float:
        runs = []
        for seed in range(20):
            blocked = ~maze_grid(21, 21, density=0.3, wall_length=8, go_straight=go_straight, seed=seed).free
            for line in (*blocked, *blocked.T):
                run = 0
                for cell in line:
                    run = run + 1 if cell else 0
                    if run:
                        runs.append(run)
        return float(np.mean(runs))

    assert straight_runs(0.95) > straight_runs(0.05)


@pytest.mark.parametrize(
    "change",
    [
        {"rows": 20},
        {"cols": 2},
        {"rows": 1},
        {"rows": 21.0},
        {"density": 1.5},
        {"density": float("nan")},
        {"go_straight": -0.1},
        {"wall_length": -1},
        {"wall_length": True},
        {"seed": -1},
        {"seed": 1.5},
    ],
)
def test_bad_arguments_are_one_line_grid_errors(change: dict) -> None:
    p = {"rows": 21, "cols": 21, "density": 0.3, "wall_length": 3, "go_straight": 0.8, "seed": 0, **change}
    with pytest.raises(GridError) as info:
        maze_grid(**p)
    assert "\n" not in str(info.value) and str(info.value).startswith("maze_grid: ")
