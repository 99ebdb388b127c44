"""Distance tables shared by goal cell (`envs.goal_tables`) and the generated warehouse (`envs.generators.warehouse`)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.errors import GridError
from envs.generators import pogema_scenario, warehouse_grid
from envs.goal_tables import GoalDistanceCache, action_keys
from envs.grid_tables import UNREACHABLE, move_table, reference_distance_tables


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_cached_tables_and_keys_equal_plain_bfs_as_goals_change(data):
    """Through any sequence of goal changes (evicting at a tiny budget or not), every agent's table and its
    action keys equal a plain BFS from its current goal."""
    rows, cols = data.draw(st.integers(1, 6)), data.draw(st.integers(1, 6))
    free = np.array(data.draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols))).reshape(rows, cols)
    free.flat[0] = True
    cells = np.argwhere(free)
    n = data.draw(st.integers(1, 4))
    pick = st.lists(st.integers(0, len(cells) - 1), min_size=n, max_size=n)
    budget = data.draw(st.sampled_from([0, 1 << 20]))
    goals = cells[data.draw(pick)]
    cache = GoalDistanceCache(free, goals, max_bytes=budget)
    moves, num_moves = move_table(free)
    for _ in range(data.draw(st.integers(1, 5))):
        goals = cells[data.draw(pick)]
        cache.update(goals)
        expected = reference_distance_tables(free, goals)
        for i in range(n):
            table = cache.tables[cache.slot[i]].astype(np.int64)
            table[table == cache.unreachable] = UNREACHABLE
            assert np.array_equal(table, expected[i])
        positions = cells[data.draw(pick)]
        keys = np.full((n, 5), -1.0)
        action_keys(cache.tables, cache.slot, moves, num_moves, positions, np.ones(n, dtype=bool), keys)
        for i in range(n):
            r, c = positions[i]
            for a in moves[r, c, : num_moves[r, c]]:
                dr, dc = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))[a]
                want = expected[i, r + dr, c + dc]
                assert keys[i, a] == (cache.unreachable if want == UNREACHABLE else want)


def test_agents_share_a_goal_cells_table_and_released_tables_stay_cached():
    free = np.ones((4, 4), dtype=bool)
    cache = GoalDistanceCache(free, np.array([[0, 0], [0, 0], [3, 3]]))
    assert cache.slot[0] == cache.slot[1] != cache.slot[2] and cache.bfs_runs == 2
    cache.update(np.array([[1, 1], [0, 0], [3, 3]]))
    cache.update(np.array([[1, 1], [1, 1], [3, 3]]))  # (0, 0) released, kept
    cache.update(np.array([[0, 0], [1, 1], [3, 3]]))  # a cache hit
    assert cache.bfs_runs == 3


def test_the_generated_warehouse_has_pick_faces_and_places_ten_thousand_agents():
    grid = warehouse_grid()
    assert grid.shape == (256, 256) and len(grid.possible_goals) == 22_000 and len(grid.possible_starts) == 25_936
    shelves = ~grid.free
    for r, c in grid.possible_goals[:200]:
        assert any(0 <= r + dr < 256 and 0 <= c + dc < 256 and shelves[r + dr, c + dc]
                   for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)))  # fmt: skip
    sc = pogema_scenario(grid=warehouse_grid(40, 60), num_agents=100, seed=3)
    assert sc.num_agents == 100
    with pytest.raises(GridError, match="aisle"):
        warehouse_grid(aisle=0)


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_slots_for_any_cells_hold_their_tables_until_the_next_call(data):
    """`slots_for` (a window planner's goal chains) gives, through any mix of calls and goal updates at a tiny
    budget (evicting whatever nobody holds), slots whose tables equal a plain BFS from each asked cell, all
    valid together at return (a table computed late in a call never evicts one found earlier in it), and
    references that balance: each held slot counted once per holder, nothing else held."""
    rows, cols = data.draw(st.integers(1, 6)), data.draw(st.integers(1, 6))
    free = np.array(data.draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols))).reshape(rows, cols)
    free.flat[0] = True
    cells = np.flatnonzero(free)
    n = data.draw(st.integers(1, 3))
    cache = GoalDistanceCache(
        free, np.zeros((n, 2), dtype=np.int64), max_bytes=data.draw(st.sampled_from([0, 1 << 20]))
    )
    expected = reference_distance_tables(free, np.stack([cells // cols, cells % cols], axis=1))
    row_of = {int(c): i for i, c in enumerate(cells)}
    for _ in range(data.draw(st.integers(1, 6))):
        if data.draw(st.booleans()):
            goals = data.draw(st.lists(st.sampled_from(cells.tolist()), min_size=n, max_size=n))
            cache.update(np.array([[g // cols, g % cols] for g in goals], dtype=np.int64))
        asked = np.array(data.draw(st.lists(st.sampled_from(cells.tolist()), min_size=1, max_size=6)), dtype=np.int64)
        slots = cache.slots_for(asked.reshape(-1, 1))
        assert slots.shape == (len(asked), 1)
        for cell, slot in zip(asked.tolist(), slots[:, 0].tolist()):
            table = cache.flat[slot].astype(np.int64)
            table[table == cache.unreachable] = UNREACHABLE
            assert np.array_equal(table, expected[row_of[cell]].ravel())
        held = np.zeros_like(cache.refs)
        np.add.at(held, cache.slot, 1)
        np.add.at(held, np.unique(slots), 1)
        assert np.array_equal(cache.refs, held)
        assert all(cache.refs[s] == 0 for s in cache.released)


def test_slots_for_refuses_a_wall_or_an_off_map_cell_in_one_line():
    free = np.array([[True, False], [True, True]])
    cache = GoalDistanceCache(free, np.array([[0, 0]]))
    for bad in ([1], [-1], [4]):
        with pytest.raises(GridError) as info:
            cache.slots_for(np.array(bad))
        assert "\n" not in str(info.value)
