"""The decentralized interface (policies/decentralized.py): agent i's action from its own POMAPF view and the static
map only, in every joint shape, one agent per process, and the locality property (tests/locality.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

import envs
import hybrid
from envs.grid_tables import UNREACHABLE, distance_tables
from envs.mapf_observation import ObservationError, pogema_list
from envs.pomapf_observation import POMAPFObserver, pomapf_list
from envs.rules import MOVES
from policies.decentralized import DecentralizedGreedy, StaticMap, agent_seed
from policies.interface import LIFELONG_AGENTS
from tests.locality import assert_local, local_cases

RULES = [envs.EnvSettings(collision=c, on_target=t, max_episode_steps=24, obs_radius=2) for c, t in
         (("soft", "finish"), ("priority", "nothing"), ("soft", "restart"))]  # fmt: skip


def greedy(rules: envs.EnvSettings, seed: int = 3) -> DecentralizedGreedy:
    agent = hybrid.make_agent("decentralized_greedy", seed=seed, settings=rules)
    assert isinstance(agent, DecentralizedGreedy)
    return agent


def play(rules: envs.EnvSettings, observation_type: str, decide) -> np.ndarray:
    """The joint actions of one episode on a crowded map, `decide(env, observation)` choosing them."""
    scenario = envs.pogema_scenario(size=9, density=0.2, num_agents=10, seed=5)
    env = envs.MAPFEnv(scenario, settings=rules, observation_type=observation_type)
    observation, _ = env.reset(seed=0)
    actions, done = [], False
    while not done:
        actions.append(np.asarray(decide(env, observation)))
        observation, _, terminated, truncated, _ = env.step(actions[-1])
        done = terminated or truncated
    return np.array(actions)


@pytest.mark.parametrize("rules", RULES, ids=lambda r: r.on_target)
def test_every_joint_shape_gives_the_same_actions(rules):
    """The MAPF and POMAPF joint forms, POGEMA's lists of both, the env itself, and one `LocalAgent` per agent
    built on its own (one process per robot) all decide alike."""
    agents = {name: greedy(rules) for name in ("mapf", "pomapf", "mapf_list", "pomapf_list", "env")}
    scenario = envs.pogema_scenario(size=9, density=0.2, num_agents=10, seed=5)
    for name in ("pomapf", "pomapf_list"):
        agents[name].set_map(scenario)
    expected = play(rules, "MAPF", lambda env, obs: agents["mapf"].act(obs))
    assert (expected != 0).sum() > 20  # the agents do move
    assert np.array_equal(play(rules, "MAPF", lambda env, obs: agents["mapf_list"].act(pogema_list(obs))), expected)
    assert np.array_equal(play(rules, "MAPF", lambda env, obs: agents["env"].act(env)), expected)
    assert np.array_equal(play(rules, "POMAPF", lambda env, obs: agents["pomapf"].act(obs)), expected)
    assert np.array_equal(play(rules, "POMAPF", lambda env, obs: agents["pomapf_list"].act(pomapf_list(obs))), expected)

    robots = [
        greedy(rules).local_agent(StaticMap(scenario.grid.free, tuple(start), rules.obs_radius, i))
        for i, start in enumerate(np.asarray(scenario.starts).tolist())
    ]

    def one_process_each(env, obs):
        actions = [robot.act_one(view) for robot, view in zip(robots, pomapf_list(obs))]
        return np.where(env.state.active, actions, 0)

    assert np.array_equal(play(rules, "POMAPF", one_process_each), expected)


@pytest.mark.parametrize("observation_type", ["POMAPF", "MAPF"])
@pytest.mark.parametrize("rules", RULES, ids=lambda r: r.on_target)
def test_act_parallel_plays_pettingzoo_as_the_joint_env(rules, observation_type):
    scenario = envs.pogema_scenario(size=9, density=0.2, num_agents=10, seed=5)
    joint = greedy(rules)
    expected = play(rules, "MAPF", lambda env, obs: joint.act(obs))
    agent = greedy(rules)
    if observation_type == "POMAPF":
        agent.set_map(scenario)
    env = envs.MAPFParallelEnv(scenario, settings=rules, observation_type=observation_type)
    observations, _ = env.reset(seed=0)
    for t, row in enumerate(expected):
        actions = agent.act_parallel(observations)
        assert actions == {name: int(row[int(name.split("_")[1])]) for name in env.agents}, f"step {t}"
        observations, *_ = env.step(actions)
    assert not env.agents


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(local_cases())
def test_decentralized_greedy_is_local(case):
    """Moving, adding or removing agents out of agent 0's sight, or changing the others' goals, never changes its
    actions."""
    assert_local(lambda rules: greedy(rules, seed=11), case)


def test_the_locality_test_catches_a_centralized_agent():
    """PIBT reads the whole team from the joint observation: the same property fails for it."""

    @settings(
        max_examples=400,
        deadline=None,
        database=None,
        phases=[Phase.generate],  # the first counterexample is enough: no shrinking
        suppress_health_check=list(HealthCheck),
    )
    @given(local_cases(kinds=("move", "add", "remove")))
    def check(case):
        assert_local(lambda rules: hybrid.make_agent("pibt", seed=11, settings=rules), case)

    with pytest.raises(AssertionError, match="out of its sight") as caught:
        check()
    print(caught.value)


@st.composite
def scenes(draw):
    """A map, a team on distinct free cells with goals, and a radius."""
    rows, cols = draw(st.integers(2, 8)), draw(st.integers(2, 8))
    free = np.array(draw(st.lists(st.integers(0, 4), min_size=rows * cols, max_size=rows * cols))).reshape(rows, cols)
    free = free > 0
    cells = np.argwhere(free)
    n = draw(st.integers(1, max(1, min(6, len(cells)))))
    positions = cells[draw(st.permutations(range(len(cells))))[:n]] if len(cells) else cells
    goals = (
        cells[draw(st.lists(st.integers(0, max(0, len(cells) - 1)), min_size=n, max_size=n))] if len(cells) else cells
    )
    return free, positions, goals, draw(st.integers(1, 3))


@settings(max_examples=120, deadline=None)
@given(scenes(), st.integers(0, 2**32))
def test_greedy_steps_along_a_shortest_path_onto_an_unseen_cell(scene, seed):
    """Each agent moves one step closer to its goal onto a cell where it sees no agent, and waits only on its goal,
    cut off from it, or when every such step holds an agent."""
    free, positions, goals, radius = scene
    if not len(positions):
        return
    rules = envs.EnvSettings(on_target="nothing", obs_radius=radius)
    agent = greedy(rules, seed)
    agent.set_map(free, positions)
    joint = POMAPFObserver(free, positions, radius).joint(positions, np.ones(len(positions), bool), goals)
    actions = agent.act(joint)
    taken = {tuple(p) for p in positions.tolist()}
    for (r, c), goal, action in zip(positions.tolist(), goals, actions):
        dist = distance_tables(free, goal[None])[0]
        steps = [
            (r + int(dr), c + int(dc))
            for dr, dc in MOVES[1:]
            if 0 <= r + dr < free.shape[0] and 0 <= c + dc < free.shape[1] and dist[r + dr, c + dc] == dist[r, c] - 1
        ]
        open_steps = [cell for cell in steps if cell not in taken]
        if action == 0:
            assert dist[r, c] in (0, UNREACHABLE) or not open_steps
        else:
            assert (r + int(MOVES[action, 0]), c + int(MOVES[action, 1])) in open_steps


def test_each_agent_draws_from_its_own_generator():
    assert len({agent_seed(0, i) for i in range(100)} | {agent_seed(1, i) for i in range(100)}) == 200
    rules = RULES[1]
    free = np.ones((5, 5), dtype=bool)  # two equally short ways to the goal: the draw decides
    one = greedy(rules, seed=0).local_agent(StaticMap(free, (0, 0), rules.obs_radius, 0))
    views = [{"obstacles": np.zeros((5, 5)), "agents": np.zeros((5, 5)), "xy": (0, 0), "target_xy": (4, 4)}] * 40
    first = [one.act_one(v) for v in views]
    again = greedy(rules, seed=0).local_agent(StaticMap(free, (0, 0), rules.obs_radius, 0))
    assert [again.act_one(v) for v in views] == first and set(first) == {2, 4}


DATA = json.loads((Path(__file__).parent / "data" / "pogema_pomapf_observations.json").read_text())["episodes"]


def test_greedy_acts_on_pogemas_own_pomapf_list_as_on_our_env():
    """POGEMA's recorded POMAPF lists (tuples, its soft-collision quirk and all) give the actions our env's give,
    to every agent whose views so far were POGEMA's exactly (where POGEMA forgot an agent, its neighbours saw a
    gap, and from then on may decide otherwise)."""
    from tests.test_pomapf import replay

    compared = 0
    for episode in DATA:
        env = envs.MAPFEnv.from_pogema(**episode["grid_config"])
        on_pogema, on_ours = greedy(env.settings), greedy(env.settings)
        on_pogema.set_map(env.scenario)
        on_ours.set_map(env.scenario)
        differed = np.zeros(env.num_agents, dtype=bool)
        for ours, _, theirs, _, _ in replay(episode):
            differed |= [not np.array_equal(v["agents"], w) for v, w in zip(theirs, ours["agents"])]
            same = on_pogema.act(theirs) == on_ours.act(ours)
            assert same[~differed].all(), episode["grid_config"]["seed"]
            compared += int((~differed).sum())
    assert compared > 2000


def test_inputs_it_cannot_read_are_one_line_errors():
    rules = RULES[0]
    env = envs.MAPFEnv(envs.pogema_scenario(size=6, num_agents=2, seed=1), settings=rules, observation_type="POMAPF")
    observation, _ = env.reset(seed=0)
    agent = greedy(rules)
    with pytest.raises(ObservationError, match=r"set_map\(env.scenario\)") as caught:
        agent.act(observation)
    assert "\n" not in str(caught.value)
    agent.set_map(env.scenario)
    with pytest.raises(ObservationError, match="obs_radius=2"):
        agent.act({**observation, "obstacles": observation["obstacles"][:, :3, :3]})
    with pytest.raises(ObservationError, match="not a free cell"):
        agent.act({**observation, "xy": observation["xy"] + 100})
    with pytest.raises(ObservationError, match="POMAPF or MAPF"):
        agent.act(np.zeros((2, 3, 5, 5)))
    other = envs.EnvSettings(collision="priority", on_target="finish", max_episode_steps=24, obs_radius=2)
    with pytest.raises(Exception, match="settings=env.settings"):
        greedy(other).act(env)


def test_it_is_registered_for_every_rule_set():
    assert "decentralized_greedy" in hybrid.algorithm_names() and "decentralized_greedy" in LIFELONG_AGENTS
    for rules in RULES:
        assert isinstance(hybrid.make_agent("decentralized_greedy", settings=rules), DecentralizedGreedy)
