"""`lifelong_mamcts` (hybrid.mcts.lifelong): its kernels equal their plain-Python twins, its episodes are valid,
it is PIBT when it searches nothing, and it is registered for lifelong MAPF."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import envs
import hybrid
from envs.grid_tables import goal_distances, move_table
from envs.rules import FINISH, NOTHING, RESTART, SOFT
from envs.validate import validate_episode
from hybrid.errors import ConfigError
from hybrid.eval.agents import AlgorithmError
from hybrid.mcts.lifelong import LifelongMAMCTS, kernels
from hybrid.mcts.lifelong.agent import _goal_tables
from hybrid.mcts.lifelong.reference import GoalCache, reference_rollout_value, reference_valid_moves
from policies.base import PolicyError
from policies.interface import LIFELONG_AGENTS

LIFELONG = envs.EnvSettings(collision="soft", on_target="restart", max_episode_steps=24, obs_radius=5)


@st.composite
def small_states(draw):
    """A small map with agents on distinct free cells, goals, priorities' last steps and first actions."""
    rows, cols = draw(st.integers(3, 6)), draw(st.integers(3, 6))
    free = np.array(draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols)), dtype=bool)
    free = free.reshape(rows, cols)
    cells = np.argwhere(free)
    if len(cells) < 2:
        free[:] = True
        cells = np.argwhere(free)
    n = draw(st.integers(1, min(5, len(cells))))
    pick = draw(st.permutations(range(len(cells))))
    positions = cells[list(pick[:n])].astype(np.int64)
    goals = cells[[draw(st.integers(0, len(cells) - 1)) for _ in range(n)]].astype(np.int64)
    boost = 1 << 20  # a boosted agent's last goal step (hybrid.mcts.lifelong.agent.BOOST)
    last = np.array([draw(st.sampled_from([0, 1, 2, 3, -boost, 2 - boost])) for _ in range(n)], dtype=np.int64)
    first = np.array([draw(st.integers(0, 4)) for _ in range(n)], dtype=np.int64)
    k = draw(st.integers(0, 2))  # known future goals
    future = cells[[draw(st.integers(0, len(cells) - 1)) for _ in range(n * k)]].reshape(n, k, 2).astype(np.int64)
    return free, positions, goals, last, first, future


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    small_states(),
    st.sampled_from([FINISH, NOTHING, RESTART]),
    st.booleans(),
    st.integers(1, 6),
    st.integers(0, 2**32),
    st.integers(1, 4),
)
def test_rollout_value_equals_its_reference(state, on_target, resample, horizon, seed, capacity):
    free, positions, goals, last, first, future = state
    n, (rows, cols) = len(positions), free.shape
    active = np.ones(n, dtype=bool)
    if on_target == FINISH:
        active = ~np.all(positions == goals, axis=1)
    tie = np.linspace(0.1, 0.9, n)
    tables = _goal_tables(free)
    tables = tables._replace(tables=tables.tables[:capacity])  # a small cache: agents park when it is full
    moves, num_moves = move_table(free)
    dist = np.array(goal_distances(free, goals))
    before = dist.copy()
    pscratch, ws, sim = kernels.make_scratches(rows, cols, n)
    rng = np.array([seed], dtype=np.uint64)
    got = kernels.rollout_value(
        free, moves, num_moves, dist, tables, SOFT, on_target, positions, goals, future, active, last, tie, 2, 40,
        first, horizon, 0.9, 0.1, resample, rng, pscratch, ws, sim, np.zeros(n, dtype=np.int64),
    )  # fmt: skip
    py_rng = [seed]
    want = reference_rollout_value(
        free, SOFT, on_target, positions, goals, future, active, last, tie, 2, 40, first, horizon, 0.9, 0.1, resample,
        py_rng, GoalCache(capacity),
    )  # fmt: skip
    assert got == pytest.approx(want, abs=1e-9)
    assert int(rng[0]) == py_rng[0]  # the same draws, in the same order
    assert np.array_equal(dist, before)  # the rows of drawn goals are put back


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(3, 5), st.integers(1, 2), st.integers(0, 2**32), st.data())
def test_rollouts_take_the_known_goals_in_turn(size, n, seed, data):
    """Few agents on an open map reach several goals in a long rollout: each takes its known next goals in
    order (as the twin does), then parks (or draws one with resample)."""
    free = np.ones((size, size), dtype=bool)
    cells = np.argwhere(free).astype(np.int64)
    pick = data.draw(st.permutations(range(len(cells))))
    positions = cells[list(pick[:n])]
    goals, future = (cells[data.draw(st.lists(st.integers(0, len(cells) - 1), min_size=n * m, max_size=n * m))]
                     for m in (1, 3))  # fmt: skip
    future = future.reshape(n, 3, 2)
    resample = data.draw(st.booleans())
    active, last, tie, first = np.ones(n, dtype=bool), np.zeros(n, dtype=np.int64), np.linspace(0.1, 0.9, n), \
        np.zeros(n, dtype=np.int64)  # fmt: skip
    tables = _goal_tables(free)
    moves, num_moves = move_table(free)
    dist = np.array(goal_distances(free, goals))
    pscratch, ws, sim = kernels.make_scratches(size, size, n)
    rng = np.array([seed], dtype=np.uint64)
    got = kernels.rollout_value(
        free, moves, num_moves, dist, tables, SOFT, RESTART, positions, goals, future, active, last, tie, 0, 40,
        first, 16, 0.9, 0.1, resample, rng, pscratch, ws, sim, np.zeros(n, dtype=np.int64),
    )  # fmt: skip
    py_rng = [seed]
    want = reference_rollout_value(
        free, SOFT, RESTART, positions, goals, future, active, last, tie, 0, 40, first, 16, 0.9, 0.1, resample,
        py_rng, GoalCache(64),
    )  # fmt: skip
    assert got == pytest.approx(want, abs=1e-9)
    assert int(rng[0]) == py_rng[0]


@settings(max_examples=80, deadline=None)
@given(small_states(), st.data())
def test_valid_moves_equal_their_reference(state, data):
    free, positions, _, _, _, _ = state
    n = len(positions)
    moves, num_moves = move_table(free)
    tree = np.array(data.draw(st.permutations(range(n))), dtype=np.int64)
    claimed = np.zeros(free.size, dtype=np.int64)
    chosen = np.zeros(n, dtype=np.int64)
    out = np.zeros(5, dtype=np.int64)
    for level in range(n):
        count = kernels._valid_moves(free, moves, num_moves, positions, tree, level, chosen, claimed, 1, out)
        want = reference_valid_moves(free, positions, tree, list(chosen[:level]), level)
        assert sorted(out[:count].tolist()) == want
        chosen[level] = want[data.draw(st.integers(0, len(want) - 1))] if want else 0
        a = tree[level]
        cell = positions[a] + envs.rules.MOVES[chosen[level]]
        claimed[cell[0] * free.shape[1] + cell[1]] = 1


def lifelong_env(seed: int, agents: int = 16, size: int = 10, steps: int = 24) -> envs.MAPFEnv:
    return envs.MAPFEnv.from_pogema(
        size=size, density=0.3, num_agents=agents, seed=seed, collision_system="soft", on_target="restart",
        max_episode_steps=steps, obs_radius=5, observation_type="MAPF",
    )  # fmt: skip


def play(agent, env: envs.MAPFEnv, seed: int) -> tuple[list, list, list, dict]:
    obs, _ = env.reset(seed=seed)
    agent.reset()
    actions, positions, active, done = [], [], [], False
    while not done:
        a = agent.act(obs)
        actions.append(a.copy())
        obs, _, terminated, truncated, info = env.step(a)
        positions.append(info["positions"])
        active.append(np.ones(len(a), dtype=bool))
        done = terminated or truncated
    return actions, positions, active, info["metrics"]


@pytest.mark.parametrize("seed, resample", [(0, False), (1, True)])
def test_episodes_are_valid_and_deterministic_given_the_seed(seed, resample):
    env = lifelong_env(seed)
    spec = f"lifelong_mamcts:iterations=12,horizon=6,resample_goals={resample}"
    agent = hybrid.make_agent(spec, seed=seed, settings=env.settings)
    first, positions, active, metrics = play(agent, lifelong_env(seed), seed)
    env.reset(seed=seed)
    starts = env.get_state().positions.copy()
    validate_episode(env.world.free, env.world.goals, starts, positions, active, on_target=RESTART)
    again, _, _, metrics_again = play(agent, lifelong_env(seed), seed)
    assert all(np.array_equal(a, b) for a, b in zip(first, again))
    assert metrics == metrics_again


@pytest.mark.parametrize("options", ["iterations=0", "tree_agents=0"])
def test_searching_nothing_is_pibt_step_for_step(options):
    env = lifelong_env(3)
    pibt = hybrid.make_agent("pibt", seed=4, settings=env.settings)
    mcts = hybrid.make_agent(f"lifelong_mamcts:{options}", seed=4, settings=env.settings)
    want, _, _, _ = play(pibt, lifelong_env(3), 3)
    got, _, _, _ = play(mcts, lifelong_env(3), 3)
    assert all(np.array_equal(a, b) for a, b in zip(got, want))


def test_classic_rules_are_planned_too():
    sc = envs.load_suite("cooperative-16x16")[1].first(6)
    for on_target in ("finish", "nothing"):
        settings = envs.EnvSettings(collision="soft", on_target=on_target, max_episode_steps=16)
        env = envs.MAPFEnv(sc, observation_type="MAPF", **settings.env_kwargs())
        obs, _ = env.reset(seed=0)
        agent = hybrid.make_agent("lifelong_mamcts:iterations=8,horizon=4", seed=0, settings=settings)
        done = False
        while not done:
            obs, _, terminated, truncated, _ = env.step(agent.act(obs))
            done = terminated or truncated


def test_it_is_registered_for_lifelong_mapf():
    assert "lifelong_mamcts" in LIFELONG_AGENTS
    assert "lifelong_mamcts" in hybrid.algorithm_names()
    assert isinstance(hybrid.make_agent("lifelong_mamcts", settings=LIFELONG), LifelongMAMCTS)


@pytest.mark.parametrize(
    "spec",
    [
        "lifelong_mamcts:iterations=-1",
        "lifelong_mamcts:gamma=2.0",
        "lifelong_mamcts:horizon=0",
        "lifelong_mamcts:boosts=-1",
        "lifelong_mamcts:boost_horizon=0",
        "lifelong_mamcts:future_goals=2",
    ],
)
def test_bad_options_are_one_line_errors(spec):
    with pytest.raises(AlgorithmError) as caught:
        hybrid.make_agent(spec, settings=LIFELONG)
    assert "\n" not in str(caught.value)
    with pytest.raises(AlgorithmError, match="has no option"):
        hybrid.make_agent("lifelong_mamcts:depth=3", settings=LIFELONG)
    with pytest.raises(ConfigError, match="resample_goals"):
        LifelongMAMCTS(resample_goals=1)  # type: ignore[arg-type]


def test_a_deviation_from_pibt_needs_paired_evidence():
    """With an impossible gain asked for the search never overrides PIBT: the check, not the tree, decides."""
    env = lifelong_env(5)
    pibt = hybrid.make_agent("pibt", seed=2, settings=env.settings)
    mcts = LifelongMAMCTS(seed=2, settings=env.settings, iterations=16, horizon=6, min_gain=1e9)
    want, _, _, _ = play(pibt, lifelong_env(5), 5)
    got, _, _, _ = play(mcts, lifelong_env(5), 5)
    assert mcts.stats["deviations"] == 0
    assert all(np.array_equal(a, b) for a, b in zip(got, want))


# A 5x5 puzzle where PIBT jams for good: agent 0 in the dead end (0, 1) must go to (1, 2), past agent 1 at
# (0, 0), whose goal is (0, 1); the only place to pass is the siding (3, 4) nine cells away. Without a strict
# priority for agent 0 both wait forever (their priorities rise together and the tie-break stays).
JAM = "..###\n.#.##\n.#..#\n..#..\n#...#"


def jam_env(steps: int = 48) -> envs.MAPFEnv:
    return envs.MAPFEnv.from_pogema(
        map=JAM, num_agents=2, seed=20000, collision_system="soft", on_target="restart", max_episode_steps=steps,
        obs_radius=5, observation_type="MAPF",
    )  # fmt: skip


def test_a_boost_unties_a_jam_pibt_keeps():
    env = jam_env()
    _, _, _, pibt = play(hybrid.make_agent("pibt", seed=0, settings=env.settings), jam_env(), 0)
    agent = LifelongMAMCTS(seed=0, settings=env.settings)
    _, _, _, ours = play(agent, jam_env(), 0)
    assert pibt["arrivals"] == 0
    assert agent.stats["boosts"] >= 1 and ours["arrivals"] >= 2
    unboosted = LifelongMAMCTS(seed=0, settings=env.settings, boost_budget=0)  # no room for a boost's rollouts
    _, _, _, without = play(unboosted, jam_env(), 0)
    assert unboosted.stats["boosts"] == 0 and without["arrivals"] == 0


def test_future_goals_come_from_the_env_or_an_observation_that_carries_them():
    """future_goals=true reads each agent's next 2 goals from MAPFEnv(future_goals=2)'s observation or the env
    itself (the same actions either way, valid moves); a plain observation is refused in one line."""
    env = lifelong_env(7, agents=6, size=8, steps=16)
    agent = LifelongMAMCTS(seed=0, settings=env.settings, iterations=8, horizon=6, future_goals=True)
    assert agent.future_goals_needed == 2 and LifelongMAMCTS(settings=env.settings).future_goals_needed == 0
    obs, _ = env.reset(seed=0)
    with pytest.raises(PolicyError, match=r"MAPFEnv\(\.\.\., future_goals=2\)") as caught:
        agent.act(obs)
    assert "\n" not in str(caught.value)
    told = envs.MAPFEnv(env.scenario, settings=env.settings, observation_type="MAPF", future_goals=2)
    obs, _ = told.reset(seed=0)
    starts = told.get_state().positions.copy()
    from_obs = LifelongMAMCTS(seed=0, settings=env.settings, iterations=8, horizon=6, future_goals=True)
    from_env = LifelongMAMCTS(seed=0, settings=env.settings, iterations=8, horizon=6, future_goals=True)
    positions, done = [], False
    while not done:
        actions = from_obs.act(obs)
        assert np.array_equal(actions, from_env.act(told))
        obs, _, terminated, truncated, info = told.step(actions)
        positions.append(info["positions"])
        done = terminated or truncated
    active = [np.ones(len(starts), dtype=bool)] * len(positions)
    validate_episode(told.world.free, told.world.goals, starts, positions, active, on_target=RESTART)
