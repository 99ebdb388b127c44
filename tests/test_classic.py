"""The search under classic MAPF (agents stay on their goals): a reward that pays for staying, not for
arriving again; PIBT's own priorities in the search; the check that keeps the default policy's action."""

from __future__ import annotations

import numpy as np
import pytest

import envs
import hybrid
from envs.settings import EnvSettings
from envs.validate import validate_episode
from hybrid.mcts.sim import make_sim_world, sim_state, simulate_step
from policies.pibt import ElapsedPriorities

CLASSIC = EnvSettings(collision="soft", on_target="nothing", max_episode_steps=48)


def corridor() -> envs.Scenario:
    """One agent in a 1x3 corridor, its goal in the middle."""
    return envs.Scenario(envs.Grid.from_string("..."), [(0, 0)], [(0, 1)])


def step_rewards(on_target: str, moves: list[int]) -> list[float]:
    """The search's reward for each of `moves` played by the corridor's agent from its start."""
    sc = corridor()
    world = envs.MAPFEnv(sc, on_target=on_target).world
    sim_world = make_sim_world(world.free, world.goals, envs.grid_tables.goal_distances(world.free, world.goals))
    params = hybrid.SearchConfig().params(world)
    state = sim_state(sc.starts, np.ones(1, dtype=bool), np.array(sc.goals), 0)
    scratch = (envs.random.new_rng(0), world.workspace(), np.zeros(1, bool), np.zeros(1, bool), np.zeros(2, np.int64))
    return [simulate_step(sim_world, params, state, np.array([a]), *scratch) for a in moves]


def test_staying_pays_and_bouncing_does_not():
    gamma = hybrid.SearchConfig().gamma
    right, left, wait = 4, 3, 0
    stay = step_rewards("nothing", [right, wait, wait])
    bounce = step_rewards("nothing", [right, right, left])
    assert stay == pytest.approx([1 - gamma] * 3)
    assert bounce == pytest.approx([1 - gamma, 0.0, 1 - gamma])  # leaving costs, coming back earns no bonus
    assert step_rewards("finish", [right]) == [1.0]  # the paper's reward is unchanged


def test_the_distance_tail_counts_an_agent_on_its_goal_when_agents_stay():
    from hybrid.mcts.rollouts import distance_tail

    world = envs.MAPFEnv(corridor(), on_target="nothing").world
    dist = envs.grid_tables.goal_distances(world.free, world.goals)
    params = hybrid.SearchConfig().params(world)
    on_goal, one_away = np.array([[0, 1]]), np.array([[0, 0]])
    active = np.ones(1, dtype=bool)
    assert distance_tail(dist, on_goal, active, 0, params) == pytest.approx(1.0)
    assert distance_tail(dist, one_away, active, 0, params) == pytest.approx(1.0)  # gamma ** (1 - 1)
    finish = hybrid.SearchConfig().params(envs.MAPFEnv(corridor()).world)
    assert distance_tail(dist, on_goal, active, 0, finish) == 0.0


def test_elapsed_priorities_rise_while_away_and_drop_on_the_goal():
    priorities = ElapsedPriorities(2, envs.random.new_rng(0))
    goals = np.array([[0, 0], [5, 5]])
    away = np.array([[1, 1], [5, 5]])
    assert np.all(priorities.tie < 1.0)
    p3 = priorities.update(away, goals, 3)
    assert p3[0] - priorities.tie[0] == 3 and p3[1] == priorities.tie[1]  # agent 1 is on its goal


@pytest.mark.parametrize("collision", ["soft", "priority"])
def test_classic_mamcts_plays_valid_reproducible_episodes(collision):
    settings = EnvSettings(collision=collision, on_target="nothing", max_episode_steps=40)
    sc = envs.pogema_scenario(size=12, density=0.2, num_agents=10, seed=3)
    runs = []
    for _ in range(2):
        agent = hybrid.make_agent("classic_mamcts:iterations=60,anchor=none", seed=1, settings=settings)
        env = envs.MAPFEnv(sc, observation_type="MAPF", **settings.env_kwargs())
        obs, _ = env.reset(seed=2)
        positions, active, kept, done = [], [], [], False
        while not done:
            obs, _, terminated, truncated, info = env.step(agent.act(obs))
            positions.append(info["positions"])
            active.append(info["active"])
            kept.append(agent.last_result.kept_default)
            done = terminated or truncated
        validate_episode(sc.grid.free, np.asarray(sc.goals), sc.starts, positions, active, env.world.on_target)
        runs.append((np.array(positions), kept))
    assert np.array_equal(runs[0][0], runs[1][0]) and runs[0][1] == runs[1][1]
    assert info["metrics"]["CSR"] == 1.0


def test_the_default_check_keeps_the_policys_action_unless_beaten():
    settings = EnvSettings(on_target="nothing", collision="soft", max_episode_steps=40)
    sc = envs.pogema_scenario(size=12, density=0.2, num_agents=10, seed=5)
    env = envs.MAPFEnv(sc, **settings.env_kwargs())
    env.reset(seed=0)
    kept = 0
    for _ in range(12):  # fresh agents at every state: the same first search with and without the check
        unchecked = hybrid.make_agent(
            "classic_mamcts:iterations=60,default_check_runs=0,anchor=none", seed=1, settings=settings
        )
        checked = hybrid.make_agent("classic_mamcts:iterations=60,anchor=none", seed=1, settings=settings)
        searched, chosen = unchecked.act(env), checked.act(env)
        result = checked.last_result
        if result.kept_default:
            kept += 1
            assert not result.decided.any() and not np.array_equal(searched, chosen)
        else:
            assert np.array_equal(searched, chosen)
        env.step(chosen)
    assert 0 < kept < 12
