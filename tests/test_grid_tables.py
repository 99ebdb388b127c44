"""envs.grid_tables: the compiled BFS, move table and legal mask agree with their plain-Python twins."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import envs
import policies
from envs import grid_tables
from envs.grid_tables import (
    UNREACHABLE,
    distance_tables,
    goal_distances,
    legal_actions,
    move_table,
    reference_distance_tables,
    reference_legal_actions,
    reference_move_table,
)

PROPERTY = settings(max_examples=150, deadline=None)
maps = arrays(bool, st.tuples(st.integers(1, 8), st.integers(1, 8)), elements=st.booleans())


@st.composite
def map_and_cells(draw, max_cells: int = 6, free_only: bool = True):
    """A random map (possibly split into components) and up to `max_cells` cells on it, repeats allowed."""
    free = draw(maps)
    free[draw(st.integers(0, free.shape[0] - 1)), draw(st.integers(0, free.shape[1] - 1))] = True
    cells = [tuple(int(v) for v in cell) for cell in (np.argwhere(free) if free_only else np.argwhere(free | True))]
    picked = draw(st.lists(st.sampled_from(cells), min_size=1, max_size=max_cells))
    return free, np.array(picked, dtype=np.int64)


@PROPERTY
@given(map_and_cells())
def test_distance_tables_agree_with_the_reference(case):
    free, sources = case
    dist = distance_tables(free, sources)
    assert dist.dtype == np.int64 and dist.shape == (len(sources), *free.shape)
    assert np.array_equal(dist, reference_distance_tables(free, sources))
    assert np.array_equal(distance_tables(free.astype(np.int8), sources.astype(np.int32).tolist()), dist)
    assert np.all(dist[:, ~free] == UNREACHABLE)


@PROPERTY
@given(map_and_cells())
def test_distances_are_symmetric_and_one_step_apart(case):
    free, cells = case
    dist = distance_tables(free, cells)
    for i, a in enumerate(cells):  # d(a, b) == d(b, a): the same table serves goals and starts
        for j, b in enumerate(cells):
            assert dist[i, b[0], b[1]] == dist[j, a[0], a[1]]
    reached = dist < UNREACHABLE
    for axis in (1, 2):  # neighbouring reached cells differ by at most one move
        both = np.logical_and(
            np.take(reached, range(1, free.shape[axis - 1]), axis=axis),
            np.take(reached, range(0, free.shape[axis - 1] - 1), axis=axis),
        )
        step = np.abs(np.diff(np.where(reached, dist, 0), axis=axis))
        assert np.all(step[both] <= 1)


@settings(max_examples=50, deadline=None)
@given(map_and_cells())
def test_goal_distances_caches_a_read_only_copy(case):
    free, goals = case
    first = goal_distances(free, goals)
    assert not first.flags.writeable and goal_distances(free.copy(), goals.copy()) is first
    assert np.array_equal(first, distance_tables(free, goals))


@PROPERTY
@given(maps)
def test_move_table_agrees_with_the_reference(free):
    moves, num_moves = move_table(free)
    assert moves.shape == (*free.shape, 5) and num_moves.shape == free.shape
    expected = reference_move_table(free)
    for r in range(free.shape[0]):
        for c in range(free.shape[1]):
            assert moves[r, c, : num_moves[r, c]].tolist() == expected[r][c]


@PROPERTY
@given(map_and_cells(max_cells=8, free_only=False))
def test_legal_actions_agree_with_the_reference(case):
    free, positions = case
    legal = legal_actions(free, positions)
    assert legal.dtype == np.bool_ and legal.shape == (len(positions), 5)
    assert legal.tolist() == reference_legal_actions(free, positions)
    moves, num_moves = move_table(free)
    for (r, c), row in zip(positions.tolist(), legal):  # the mask and the move table say the same
        assert np.flatnonzero(row).tolist() == moves[r, c, : num_moves[r, c]].tolist()


def test_known_corridor():
    free = np.array([[True, True, False, True]])
    dist = distance_tables(free, np.array([[0, 0]]))
    assert dist[0].tolist() == [[0, 1, UNREACHABLE, UNREACHABLE]]
    assert legal_actions(free, np.array([[0, 1]])).tolist() == [[True, False, False, True, False]]
    assert reference_move_table(free)[0][0] == [0, 4]


def test_policies_reexport_the_envs_definitions():
    assert policies.UNREACHABLE == grid_tables.UNREACHABLE
    assert policies.distance_tables is grid_tables.distance_tables
    assert policies.goal_distances is grid_tables.goal_distances


@pytest.mark.parametrize(
    "free, sources, match",
    [
        (np.ones((3, 3), bool), [[3, 0]], "off the 3x3 map"),
        (np.ones((3, 3), bool), [[0, -1]], "off the 3x3 map"),
        (np.ones((3, 3), bool), [[0.5, 1.0]], "integer source cells"),
        (np.ones((3, 3), bool), [0, 1, 2], "integer source cells"),
        (np.ones(9, bool), [[0, 0]], "bool map"),
        (np.full((3, 3), "x"), [[0, 0]], "bool map"),
    ],
)
def test_distance_tables_refuse_bad_input_before_the_kernel(free, sources, match):
    with pytest.raises(envs.GridError, match=match):
        distance_tables(free, sources)
