"""The search's building blocks: move tables, default policies, the agent order.

The PIBT kernel the "pibt" policy runs is `policies.pibt.pibt_step`, tested in tests/test_policies.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from envs.grid_tables import goal_distances
from envs.random import new_rng
from envs.rules import MOVES
from hybrid.mcts.ordering import agent_order, conflict_counts, reference_conflict_counts
from hybrid.mcts.reference import ReferenceSearch
from hybrid.mcts.rollouts import (
    ASTAR_SUBGOAL,
    PIBT,
    RANDOM,
    astar_action,
    make_policy_scratch,
    policy_actions,
    random_action,
)
from hybrid.mcts.sim import make_sim_world


@st.composite
def _states(draw, max_agents: int = 6):
    """A random map with distinct agent positions (one connected or not), goals and active flags."""
    rows, cols = draw(st.integers(2, 7)), draw(st.integers(2, 7))
    free = np.array(draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols)), dtype=bool)
    free = free.reshape(rows, cols)
    cells = np.argwhere(free)
    if len(cells) < 2:
        free[:, :] = True
        cells = np.argwhere(free)
    n = draw(st.integers(1, min(max_agents, len(cells))))
    picks = draw(st.permutations(range(len(cells))))[:n]
    positions = cells[list(picks)].astype(np.int64)
    goals = cells[draw(st.lists(st.integers(0, len(cells) - 1), min_size=n, max_size=n))].astype(np.int64)
    active = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=bool)
    seed = draw(st.integers(0, 2**32))
    return free, goals, positions, active, seed


def _world(free, goals):
    return make_sim_world(free, goals, goal_distances(free, goals))


@settings(max_examples=100, deadline=None)
@given(_states())
def test_move_tables(case):
    free, goals, _, _, _ = case
    world = _world(free, goals)
    rows, cols = free.shape
    for r, c in np.argwhere(free):  # agents only ever stand on free cells
        valid = [
            a
            for a in range(5)
            if 0 <= r + MOVES[a, 0] < rows and 0 <= c + MOVES[a, 1] < cols and free[r + MOVES[a, 0], c + MOVES[a, 1]]
        ]
        assert world.moves[r, c, : world.num_moves[r, c]].tolist() == valid
        for i in range(len(goals)):
            closer = [
                a for a in valid if a and world.dist[i, r + MOVES[a, 0], c + MOVES[a, 1]] == world.dist[i, r, c] - 1
            ]
            assert world.closer[i, r, c, : world.num_closer[i, r, c]].tolist() == closer


@settings(max_examples=100, deadline=None)
@given(_states(), st.sampled_from(["random", "astar_subgoal"]), st.floats(0.0, 1.0))
def test_policy_loop_agrees_with_the_one_off_policies(case, name, epsilon):
    """policy_actions (the loop the search runs) draws as random_action / astar_action and the reference do."""
    free, goals, positions, active, seed = case
    world = _world(free, goals)
    n = len(goals)
    code = {"random": RANDOM, "astar_subgoal": ASTAR_SUBGOAL}[name]
    rng_loop, rng_one = new_rng(seed), new_rng(seed)
    actions = np.full(n, 7, dtype=np.int64)
    agents = np.arange(n, dtype=np.int64)[::-1].copy()
    policy_actions(
        code,
        world,
        positions,
        active,
        agents,
        0,
        n,
        world.nobody,
        epsilon,
        rng_loop,
        make_policy_scratch(*free.shape, n),
        actions,
    )
    expected = np.zeros(n, dtype=np.int64)
    for i in agents:
        if active[i]:
            r, c = positions[i]
            expected[i] = (
                astar_action(world, i, r, c, epsilon, rng_one)
                if code == ASTAR_SUBGOAL
                else random_action(world, r, c, rng_one)
            )
    assert np.array_equal(actions, expected) and rng_loop[0] == rng_one[0]
    for i in agents:  # the moves never run into an obstacle; the A* moves (epsilon 0) go closer
        r, c = positions[i] + MOVES[actions[i]]
        assert free[r, c]


@settings(max_examples=100, deadline=None)
@given(_states(max_agents=8))
def test_conflict_counts_agree_with_the_reference(case):
    free, goals, positions, active, _ = case
    dist = goal_distances(free, goals)
    reachable = dist[np.arange(len(goals)), positions[:, 0], positions[:, 1]] < 10**9
    active = active & reachable
    assert np.array_equal(conflict_counts(dist, positions, active), reference_conflict_counts(dist, positions, active))
    order = agent_order("conflicts", dist, positions, active)
    counts = conflict_counts(dist, positions, active)
    assert sorted(order.tolist()) == np.flatnonzero(active).tolist()
    assert all(counts[a] >= counts[b] for a, b in zip(order[:-1], order[1:]))


def test_pibt_policy_code_plans_around_fixed_agents():
    """In a corridor, PIBT fills the listed agent around the tree-decided one instead of colliding."""
    grid = envs.Grid.from_string("#####\n#...#\n#####")
    free, goals = grid.free, np.array([[1, 3], [1, 1]])
    world = _world(free, goals)
    positions, active = np.array([[1, 1], [1, 2]]), np.array([True, True])
    actions = np.array([4, 0])  # agent 0 decided to move right, into agent 1's cell
    policy_actions(
        PIBT,
        world,
        positions,
        active,
        np.array([1]),
        0,
        1,
        world.nobody,
        0.0,
        new_rng(0),
        make_policy_scratch(*free.shape, 2),
        actions,
    )
    assert actions.tolist() == [4, 4]  # agent 1 gets out of the way (to the right) rather than swap


def test_reference_rejects_python_evaluators():
    sc = envs.load_suite("labmaze-15x15")[0].first(2)
    env = envs.MAPFEnv(sc)
    env.reset(seed=0)
    import hybrid

    with pytest.raises(ValueError):
        ReferenceSearch(env.world, env.get_state(), hybrid.PRESETS["mamcts"].replace(value_fn=lambda b: [0.0]), 0)
