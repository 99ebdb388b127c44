"""The subgoal tracker (policies.subgoals): compiled kernels against the plain-Python oracle, and the rule."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from envs.grid_tables import UNREACHABLE, goal_distances
from policies.subgoals import (
    SubgoalTracker,
    init_subgoals,
    reference_subgoal_of,
    reference_update_subgoals,
    subgoal_of,
    subgoal_table,
    update_subgoals,
)


@st.composite
def _maps(draw, max_agents: int = 4):
    """A small random map with agents' goals and positions on free cells (positions may coincide)."""
    rows, cols = draw(st.integers(1, 7)), draw(st.integers(1, 7))
    free = np.array(draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols)), dtype=bool)
    free = free.reshape(rows, cols)
    free[0, 0] = True
    cells = np.argwhere(free)
    n = draw(st.integers(1, max_agents))
    goals = cells[draw(st.lists(st.integers(0, len(cells) - 1), min_size=n, max_size=n))]
    positions = cells[draw(st.lists(st.integers(0, len(cells) - 1), min_size=n, max_size=n))]
    subgoals = cells[draw(st.lists(st.integers(0, len(cells) - 1), min_size=n, max_size=n))]
    active = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=bool)
    return free, goals.astype(np.int64), positions.astype(np.int64), subgoals.astype(np.int64), active


@settings(max_examples=150, deadline=None)
@given(_maps())
def test_subgoal_kernels_agree_with_the_reference(case):
    free, goals, positions, subgoals, active = case
    dist = goal_distances(free, goals)
    table = subgoal_table(dist)
    for i in range(len(goals)):
        for r, c in np.argwhere(free):
            expected = reference_subgoal_of(dist[i], (r, c))
            assert subgoal_of(dist[i], r, c) == expected
            assert tuple(table[i, r, c]) == expected
    new, hit = subgoals.copy(), np.zeros(len(goals), dtype=bool)
    hits = update_subgoals(table, goals, positions, active, new, hit)
    ref_new, ref_hit = reference_update_subgoals(dist, goals, positions, active, subgoals)
    assert np.array_equal(new, ref_new) and np.array_equal(hit, ref_hit) and hits == int(ref_hit.sum())


@settings(max_examples=100, deadline=None)
@given(_maps())
def test_the_subgoal_is_two_steps_down_a_shortest_path(case):
    free, goals, positions, _, _ = case
    dist = goal_distances(free, goals)
    for i, (r, c) in enumerate(positions):
        d = dist[i, r, c]
        sr, sc = subgoal_of(dist[i], r, c)
        if d >= UNREACHABLE:
            assert (sr, sc) == (r, c)
            continue
        assert dist[i, sr, sc] == d - min(2, d)
        assert abs(sr - r) + abs(sc - c) <= 2


def test_tracker_rewards_progress_every_two_steps_and_renews():
    grid = envs.Grid.from_string("#######\n#.....#\n#######")
    goals = np.array([[1, 5]])
    tracker = SubgoalTracker(grid.free, goals)
    active = np.array([True])
    assert tracker.reset(np.array([[1, 1]])).tolist() == [[1, 3]]
    assert not tracker.update(np.array([[1, 1]]), active)[0]  # waited: same subgoal recomputed
    assert tracker.subgoals.tolist() == [[1, 3]]
    assert not tracker.update(np.array([[1, 2]]), active)[0]  # one step closer: kept
    assert tracker.subgoals.tolist() == [[1, 3]]
    assert tracker.update(np.array([[1, 3]]), active)[0]  # reached: a hit, and the next subgoal
    assert tracker.subgoals.tolist() == [[1, 5]]
    assert not tracker.update(np.array([[1, 2]]), active)[0]  # stepped back: 3 away, renewed
    assert tracker.subgoals.tolist() == [[1, 4]]
    tracker.update(np.array([[1, 3]]), active)
    tracker.update(np.array([[1, 4]]), active)
    assert not tracker.update(np.array([[1, 5]]), active)[0]  # on the goal: that is r_target, not r_subgoal


def test_init_subgoals_uses_the_table():
    sc = envs.load_suite("labmaze-15x15")[0]
    dist = goal_distances(sc.grid.free, sc.goals)
    out = np.zeros((sc.num_agents, 2), dtype=np.int64)
    init_subgoals(subgoal_table(dist), np.array(sc.starts), out)
    assert [tuple(s) for s in out] == [reference_subgoal_of(dist[i], tuple(p)) for i, p in enumerate(sc.starts)]
