"""`windowed` (policies/windowed): the compiled window search against its plain-Python twins, and the planner's
moves valid under soft collisions, deterministic, and stated about future goals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs import MAPFEnv
from envs.goal_tables import GoalDistanceCache
from envs.rules import MOVES, RESTART
from envs.validate import InvalidSolution, validate_episode, validate_transition
from policies import PIBTPolicy, PolicyError
from policies.lns import neighbour_table
from policies.windowed import WindowedPolicy
from policies.windowed.kernels import NO_PATH, make_astar_scratch, path_cost, window_astar
from policies.windowed.policy import auto_window, joint_action
from policies.windowed.reference import reference_path_cost, reference_window_cost
from policies.windowed.tables import goal_chains


@st.composite
def window_problems(draw):
    """A small map, one agent's goal chain, and random other agents in a (T + 1, cells) occupancy table."""
    rows, cols = draw(st.integers(2, 5)), draw(st.integers(2, 5))
    free = np.array(draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols)), dtype=bool)
    free = free.reshape(rows, cols)
    open_cells = np.flatnonzero(free)
    if len(open_cells) == 0:
        free[0, 0] = True
        open_cells = np.array([0])
    horizon = draw(st.integers(1, 8))
    start = int(draw(st.sampled_from(open_cells.tolist())))
    chain = draw(st.lists(st.sampled_from(open_cells.tolist()), min_size=1, max_size=3))
    occ = np.full((horizon + 1, rows * cols), -1, dtype=np.int64)
    for t in range(horizon + 1):
        for cell in open_cells.tolist():
            if cell != start or t > 0:
                occ[t, cell] = draw(st.sampled_from([-1, -1, -1, 0, 1]))
    return free, horizon, start, chain, occ, draw(st.booleans()), draw(st.sampled_from([0, 1, 3]))


def _chain_arrays(free: np.ndarray, chain: list[int]):
    cols = free.shape[1]
    cache = GoalDistanceCache(free, np.zeros((0, 2), dtype=np.int64))
    cells = np.array([[[c // cols, c % cols] for c in chain]], dtype=np.int64)
    goals, slots, tails, count = goal_chains(cache, cells)
    return cache.flat, goals[0], slots[0], tails[0], count[0]


@settings(max_examples=150, deadline=None)
@given(window_problems())
def test_window_astar_is_optimal_and_valid(problem):
    """The compiled A* finds the least window cost the reference DP finds (or none when it finds none), along a
    path that avoids every vertex and swap conflict of the occupancy table and costs what it reports."""
    free, horizon, start, chain, occ, lifelong, weight = problem
    tables, goals, slots, tails, count = _chain_arrays(free, chain)
    nbr = neighbour_table(free).astype(np.int64)
    out = np.zeros(horizon + 1, dtype=np.int64)
    scratch = make_astar_scratch(horizon, free.size, len(chain))
    got = window_astar(occ, nbr, tables, slots, goals, tails, count, lifelong, weight, start, scratch, out)
    want = reference_window_cost(
        occ, free, tables, slots.tolist(), goals.tolist(), tails.tolist(), lifelong, start, weight
    )
    assert (None if got == NO_PATH else got) == want
    if want is None:
        return
    assert out[0] == start
    cols = free.shape[1]
    for t in range(horizon):
        a, b = divmod(int(out[t]), cols), divmod(int(out[t + 1]), cols)
        assert abs(a[0] - b[0]) + abs(a[1] - b[1]) <= 1 and free[b]
        assert occ[t + 1, out[t + 1]] == -1
        assert not (out[t + 1] != out[t] and occ[t, out[t + 1]] != -1 and occ[t + 1, out[t]] == occ[t, out[t + 1]])
    cost, arrivals = path_cost(out, tables, slots, goals, tails, count, lifelong, weight)
    assert (cost, arrivals) == reference_path_cost(
        out.tolist(), tables, slots.tolist(), goals.tolist(), tails.tolist(), lifelong, weight
    )
    assert cost == got


@settings(max_examples=200, deadline=None)
@given(st.integers(2, 4), st.integers(2, 4), st.integers(1, 4), st.data())
def test_joint_action_accepts_exactly_the_valid_moves(rows, cols, n, data):
    """`joint_action` (the check before a plan's step is played) accepts a joint move exactly when the validator
    does: waits and steps onto free neighbours, no shared cell, no swap."""
    free = np.array(data.draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols))).reshape(rows, cols)
    open_cells = [(r, c) for r in range(rows) for c in range(cols) if free[r, c]]
    if len(open_cells) < n:
        return
    starts = np.array(data.draw(st.permutations(open_cells))[:n], dtype=np.int64)
    nxt = np.array([data.draw(st.tuples(st.integers(-1, rows), st.integers(-1, cols))) for _ in range(n)])
    active = np.ones(n, dtype=bool)
    try:
        validate_transition(free, starts, starts, active, nxt, active, RESTART)
        valid = True
    except (InvalidSolution, IndexError):
        valid = False
    got = joint_action(free, starts, nxt)
    assert (got is not None) == valid


def _env(seed: int = 10000, agents: int = 24, steps: int = 24, on_target: str = "restart") -> MAPFEnv:
    return MAPFEnv.from_pogema(
        size=12, density=0.3, num_agents=agents, seed=seed, collision_system="soft", on_target=on_target,
        max_episode_steps=steps, obs_radius=5,
    )  # fmt: skip


def _play(agent, env: MAPFEnv) -> tuple[list, float]:
    """Play an episode; every joint action must move each agent exactly as asked (nothing for the soft rule to
    refuse), and the recorded episode must pass the validator. Returns (actions, arrivals per step)."""
    env.reset(seed=0)
    agent.reset()
    starts = env.get_state().positions.copy()
    positions, active, actions, arrivals = [], [], [], 0
    for _ in range(env.max_episode_steps):
        before = env.get_state().positions.copy()
        a = agent.act(env)
        _, _, terminated, truncated, info = env.step(a)
        after = env.get_state().positions.copy()
        if env.world.on_target == RESTART:
            np.testing.assert_array_equal(after, before + MOVES[a])
        positions.append(after)
        active.append(env.get_state().active.copy())
        actions.append(a)
        arrivals += info["arrivals"]
        if terminated or truncated:
            break
    validate_episode(env.world.free, env.world.goals, starts, positions, active, env.world.on_target)
    return actions, arrivals / env.max_episode_steps


@pytest.mark.parametrize("options", [{}, {"future_goals": True}, {"replan_every": 3, "window": 6}])
def test_windowed_moves_are_valid_and_deterministic(options):
    env = _env()
    first, _ = _play(WindowedPolicy(seed=3, settings=env.settings, **options), env)
    again, _ = _play(WindowedPolicy(seed=3, settings=env.settings, **options), env)
    assert all(np.array_equal(a, b) for a, b in zip(first, again))


def test_windowed_plays_classic_mapf():
    env = _env(on_target="nothing", steps=32)
    _play(WindowedPolicy(seed=0, settings=env.settings), env)


def test_windowed_beats_pibt_on_a_tuning_map():
    """On one of the tuning instances (random 20x20, 64 agents), more arrivals than PIBT in 64 steps."""
    env = MAPFEnv.from_pogema(
        size=20, density=0.3, num_agents=64, seed=10000, collision_system="soft", on_target="restart",
        max_episode_steps=64, obs_radius=5,
    )  # fmt: skip
    _, pibt = _play(PIBTPolicy(seed=0, settings=env.settings), env)
    _, windowed = _play(WindowedPolicy(seed=0, settings=env.settings), env)
    assert windowed > pibt


def test_future_goals_come_from_the_env_or_an_observation_that_carries_them():
    """With future_goals=True the agent reads them from the env or from MAPFEnv(future_goals=k)'s observation
    (the same actions either way); a plain observation is refused in one line."""
    fields = dict(size=8, density=0.2, num_agents=4, seed=1, on_target="restart", collision_system="soft")
    env = MAPFEnv.from_pogema(**fields, observation_type="MAPF")
    obs, _ = env.reset(seed=0)
    agent = WindowedPolicy(settings=env.settings, future_goals=True)
    with pytest.raises(PolicyError, match=r"MAPFEnv\(\.\.\., future_goals=2\)"):
        agent.act(obs)
    assert WindowedPolicy(settings=env.settings).act(obs).shape == (4,)
    told = MAPFEnv(env.scenario, settings=env.settings, observation_type="MAPF", future_goals=agent.future_goals_needed)
    obs, _ = told.reset(seed=0)
    from_env = WindowedPolicy(settings=env.settings, future_goals=True)
    from_obs = WindowedPolicy(settings=env.settings, future_goals=True)
    for _ in range(20):
        actions = from_obs.act(obs)
        assert np.array_equal(actions, from_env.act(told))
        obs = told.step(actions)[0]


def test_a_plan_that_fails_its_check_falls_back_to_pibt():
    env = _env(steps=8)
    env.reset(seed=0)
    agent = WindowedPolicy(settings=env.settings, replan_every=4, window=4)
    env.step(agent.act(env))
    assert agent._paths is not None and agent.stats["fallbacks"] == 0
    agent._paths[:, 2] = agent._paths[0, 1]  # the stored plan's next step: everyone into one cell
    actions = agent.act(env)
    assert agent.stats["fallbacks"] == 1
    state = env.get_state()
    assert joint_action(env.world.free, state.positions, state.positions + MOVES[actions]) is not None


@pytest.mark.parametrize(
    "options",
    [
        {"window": 0},
        {"iterations": -1},
        {"time_budget": 0},
        {"replan_every": 9, "window": 4},
        {"replan_every": 17},
        {"future_goals": 1},
        {"arrival_weight": -1},
        {"arrival_weight": 1.5},
    ],
)
def test_bad_options_are_one_line_policy_errors(options):
    with pytest.raises(PolicyError) as info:
        WindowedPolicy(settings=_env().settings, **options)
    assert "\n" not in str(info.value)


def test_the_arrival_weight_unties_a_dead_end_jam():
    """A tuning puzzle (`benchmarks/lifelong_windowed.py` tune-puzzle, seed 10005): two agents queue for a dead
    end the third stands in. With arrival_weight=0 backing off to let it out costs as much as waiting, and the
    planner waits; the default weight makes the arrival worth the detour (more arrivals, moves still valid)."""
    env = MAPFEnv.from_pogema(
        map="#...#\n..##.\n..##.\n.##..\n....#", num_agents=4, seed=10005, collision_system="soft",
        on_target="restart", max_episode_steps=64, obs_radius=5,
    )  # fmt: skip
    _, unweighted = _play(WindowedPolicy(seed=0, settings=env.settings, arrival_weight=0), env)
    _, weighted = _play(WindowedPolicy(seed=0, settings=env.settings), env)
    assert weighted > 1.5 * unweighted


def test_the_default_window_shrinks_with_the_agents_and_an_explicit_one_is_kept():
    """The default window is 32 steps up to 2,048 agents, never longer, and 16 from 4,096 on (the 10,000-agent
    decision stays under a second); a given window is used as it is."""
    windows = [auto_window(n) for n in (1, 64, 2048, 2049, 3000, 4096, 10_000, 10**6)]
    assert windows[:3] == [32, 32, 32] and 16 < windows[3] < 32 and windows[-3:] == [16, 16, 16]
    assert windows == sorted(windows, reverse=True)
    env = _env()
    agent = WindowedPolicy(settings=env.settings)
    env.reset(seed=0)
    agent.act(env)
    assert agent.horizon == 32
    agent = WindowedPolicy(settings=env.settings, window=5)
    agent.act(env)
    assert agent.horizon == 5 and agent._paths is not None and agent._paths.shape[1] == 6
