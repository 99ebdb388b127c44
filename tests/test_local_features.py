"""A learned decentralized agent's features (policies/local_features.py): the team kernel the dataset writer uses
equals, agent by agent and step by step, what each agent computes from its own POMAPF views, its static map and
its memory (compiled, and its plain reference), in every on_target mode."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import envs
from envs.goal_tables import GoalDistanceCache
from envs.grid_tables import UNREACHABLE, distance_tables
from policies.local_features import (
    AGENTS,
    BEFORE,
    BLOCKED,
    COST,
    COST_NONE,
    COST_ZERO,
    ViewMemory,
    feature_shapes,
    reference_view_features,
    team_features,
    view_features,
)


def play_and_compare(size: int, density: float, agents: int, seed: int, on_target: str, radius: int) -> int:
    """Play a random-walk episode; at each step compare both feature forms for every active agent. Returns how
    many agent-steps had another agent in sight (so the test can insist the case was not empty)."""
    rules = envs.EnvSettings(collision="soft", on_target=on_target, max_episode_steps=20, obs_radius=radius)
    scenario = envs.pogema_scenario(size=size, density=density, num_agents=agents, seed=seed)
    env = envs.MAPFEnv(scenario, settings=rules, observation_type="POMAPF")
    obs, _ = env.reset(seed=seed)
    free = env.world.free
    starts = np.asarray(scenario.starts, dtype=np.int64)
    n = len(starts)
    memories = [ViewMemory() for _ in range(n)]
    plain_memories = [ViewMemory() for _ in range(n)]
    rng = np.random.default_rng(seed)
    (channels, s, _), (k,) = feature_shapes(radius)
    prev_cells = np.zeros((n, 2), dtype=np.int64)
    prev_active = np.zeros(n, dtype=np.bool_)
    crowded, done = 0, False
    while not done:
        state = env.get_state()
        cells = np.asarray(state.positions, dtype=np.int64)
        goals = np.asarray(state.current_goals(env.world), dtype=np.int64)
        active = np.asarray(state.active, dtype=np.bool_)
        cache = GoalDistanceCache(free, goals)
        spatial = np.zeros((n, channels, s, s), dtype=np.uint8)
        scalars = np.zeros((n, k), dtype=np.int16)
        team_features(free, cache.tables, cache.slot, cache.unreachable, cells, prev_cells, active, prev_active,
                      radius, spatial, scalars)  # fmt: skip
        for i in np.flatnonzero(active):
            cell = tuple(int(v) for v in starts[i] + obs["xy"][i])
            goal = tuple(int(v) for v in starts[i] + obs["target_xy"][i])
            assert cell == tuple(cells[i]) and goal == tuple(goals[i])
            dist = distance_tables(free, np.array([goal], dtype=np.int64))[0]
            one, few = view_features(free, cell, goal, obs["agents"][i], dist, UNREACHABLE, memories[i])
            assert np.array_equal(one, spatial[i]), (i, np.argwhere(one != spatial[i]))
            assert np.array_equal(few, scalars[i])
            plain, plain_few = reference_view_features(
                free, cell, goal, obs["agents"][i], dist, UNREACHABLE, plain_memories[i]
            )
            assert np.array_equal(plain, one) and np.array_equal(plain_few, few)
            crowded += int(one[AGENTS].any())
        prev_cells, prev_active = cells, active
        obs, _, terminated, truncated, _ = env.step(rng.integers(0, 5, size=n))
        done = terminated or truncated
    return crowded


@pytest.mark.parametrize("on_target", ["finish", "nothing", "restart"])
def test_team_kernel_equals_each_agents_own_features(on_target):
    assert play_and_compare(size=10, density=0.25, agents=12, seed=4, on_target=on_target, radius=3) > 20


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    size=st.integers(4, 12),
    density=st.floats(0.0, 0.4),
    agents=st.integers(1, 10),
    seed=st.integers(0, 10_000),
    on_target=st.sampled_from(["finish", "nothing", "restart"]),
    radius=st.integers(1, 5),
)
def test_team_kernel_equals_the_reference_on_random_cases(size, density, agents, seed, on_target, radius):
    cells = size * size
    agents = min(agents, max(1, int(cells * (1 - density)) // 2))
    try:
        envs.pogema_scenario(size=size, density=density, num_agents=agents, seed=seed)
    except Exception:  # a map too blocked for the team: not this test's subject
        return
    play_and_compare(size, density, agents, seed, on_target, radius)


def test_the_channels_mean_what_the_docs_say():
    """A hand-made case: a wall, a neighbour, the goal two cells right, and the neighbour seen one step before."""
    free = np.ones((3, 5), dtype=np.bool_)
    free[0, 0] = False
    cells = np.array([[1, 1], [1, 2]], dtype=np.int64)
    prev = np.array([[1, 1], [2, 2]], dtype=np.int64)
    goals = np.array([[1, 3], [0, 4]], dtype=np.int64)
    cache = GoalDistanceCache(free, goals)
    spatial = np.zeros((2, 4, 3, 3), dtype=np.uint8)
    scalars = np.zeros((2, 3), dtype=np.int16)
    both = np.ones(2, dtype=np.bool_)
    team_features(free, cache.tables, cache.slot, cache.unreachable, cells, prev, both, both, 1, spatial, scalars)
    me = spatial[0]
    assert me[BLOCKED].tolist() == [[1, 0, 0], [0, 0, 0], [0, 0, 0]]
    assert me[AGENTS].tolist() == [[0, 0, 0], [0, 0, 1], [0, 0, 0]]
    assert me[BEFORE].tolist() == [[0, 0, 0], [0, 0, 0], [0, 0, 1]]
    assert me[COST, 1, 2] == COST_ZERO - 1 and me[COST, 1, 0] == COST_ZERO + 1 and me[COST, 0, 0] == COST_NONE
    assert scalars[0].tolist() == [2, 0, 2]
