"""Agents act from observations: `act(observation)` plays the episodes `act(env)` plays, in every loop
shape (Gymnasium with wrappers, Stable-Baselines3, PettingZoo), and bad observations get one-line errors."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
import hybrid
from envs.mapf_observation import (
    ObservationError,
    agent_view,
    mapf_windows,
    padded_obstacles,
    pogema_list,
    reference_mapf_windows,
)
from envs.settings import EnvSettings
from policies.base import PolicyError
from policies.interface import RulesError

ALGORITHMS = hybrid.algorithm_names()
RULES = ("random_priority", "priority", "soft")


def spec(name: str, iterations: int = 24) -> str:
    """A cheap spec of `name` (the MCTS presets with few iterations)."""
    return f"{name}:iterations={iterations}" if name in hybrid.PRESETS else name


def scenario(suite: str = "cooperative-16x16", index: int = 1, agents: int = 6) -> envs.Scenario:
    return envs.load_suite(suite)[index].first(agents)


def play_env(agent, sc: envs.Scenario, settings: EnvSettings, seed: int) -> list[np.ndarray]:
    """Positions after every step, the agent called as act(env)."""
    env = envs.MAPFEnv(sc, **settings.env_kwargs())
    env.reset(seed=seed)
    agent.reset()
    out, done = [], False
    while not done:
        _, _, terminated, truncated, info = env.step(agent.act(env))
        out.append(info["positions"])
        done = terminated or truncated
    return out


def play_observations(agent, sc: envs.Scenario, settings: EnvSettings, seed: int, view=lambda obs: obs) -> list:
    """Positions after every step, the agent called as act(view(observation)) on the MAPF observation."""
    env = envs.MAPFEnv(sc, observation_type="MAPF", **settings.env_kwargs())
    obs, _ = env.reset(seed=seed)
    agent.reset()
    out, done = [], False
    while not done:
        obs, _, terminated, truncated, info = env.step(agent.act(view(obs)))
        out.append(info["positions"])
        done = terminated or truncated
    return out


# --- act(observation) is act(env) ------------------------------------------------------------------


@pytest.mark.parametrize("name", ALGORITHMS)
def test_episodes_from_observations_equal_episodes_from_the_env(name):
    for suite in ("cooperative-16x16", "labmaze-15x15"):
        sc = scenario(suite)
        for collision in RULES:
            settings = EnvSettings(collision=collision, max_episode_steps=12)
            by_env = play_env(hybrid.make_agent(spec(name), seed=3, settings=settings), sc, settings, seed=5)
            agent = hybrid.make_agent(spec(name), seed=3, settings=settings)
            by_obs = play_observations(agent, sc, settings, seed=5)
            assert len(by_obs) == len(by_env), (suite, collision)
            for step, (a, b) in enumerate(zip(by_obs, by_env)):
                assert np.array_equal(a, b), f"{name} {suite} {collision}: positions differ at step {step + 1}"


@pytest.mark.parametrize("name", ["pibt", "subgoal_mamcts_plus"])
def test_pogema_list_and_plain_dicts_give_the_same_episodes(name):
    settings = EnvSettings(on_target="nothing", collision="priority", max_episode_steps=16)
    sc = scenario("labmaze-15x15", 2, 8)
    make = lambda: hybrid.make_agent(spec(name), seed=1, settings=settings)  # noqa: E731
    reference = play_observations(make(), sc, settings, seed=2)
    stepless = lambda obs: [{k: v for k, v in view.items() if k not in ("active", "step")} for view in pogema_list(obs)]  # noqa: E731
    for view in (pogema_list, dict, stepless):  # POGEMA's own list has no step: the agent counts
        assert all(np.array_equal(a, b) for a, b in zip(play_observations(make(), sc, settings, 2, view), reference))


def test_a_new_episode_is_noticed_without_reset():
    settings = EnvSettings(max_episode_steps=10)
    sc = scenario(agents=8)
    agent = hybrid.make_agent(spec("subgoal_mamcts_plus"), seed=4, settings=settings)
    env = envs.MAPFEnv(sc, observation_type="MAPF", **settings.env_kwargs())
    episodes = []
    for _ in range(2):  # the loop forgets agent.reset(): step 0 tells the agent
        obs, _ = env.reset(seed=9)
        actions, done = [], False
        while not done:
            actions.append(agent.act(obs))
            obs, _, terminated, truncated, _ = env.step(actions[-1])
            done = terminated or truncated
        episodes.append(np.array(actions))
    assert np.array_equal(episodes[0], episodes[1])


def test_a_changed_observation_is_read_not_its_receipt():
    settings = EnvSettings()
    sc = scenario(agents=6)
    env = envs.MAPFEnv(sc, observation_type="MAPF")
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="read-only"):
        obs["global_xy"][0, 0] = 0
    moved = obs["global_xy"].copy()
    moved[0] = obs["global_target_xy"][0]  # agent 0 stands on its goal
    edited = obs.copy()
    edited["global_xy"] = moved
    state = env.get_state()
    state.positions[0] = sc.goals[0]
    state.active[0], state.arrival[0] = False, 0  # with "finish" an agent on its goal has left
    edited["active"] = state.active.copy()
    env.set_state(state)
    a, b = hybrid.make_agent("pibt", settings=settings), hybrid.make_agent("pibt", settings=settings)
    assert np.array_equal(a.act(edited), b.act(env))


# --- the observation types ---------------------------------------------------------------------------


@pytest.mark.parametrize("collision", RULES)
def test_mapf_observation_passes_the_checkers(collision):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = envs.MAPFEnv(scenario(), collision=collision, observation_type="MAPF")
    check_env(env, skip_render_check=True)
    with pytest.warns(UserWarning):  # SB3 advises flattening multi-dimensional keys: advice, not failure
        sb3_check_env(envs.MAPFEnv(scenario(), collision=collision, observation_type="MAPF"))
    made = gymnasium.make("MAPF-v0", scenario=scenario(), observation_type="MAPF")
    obs, _ = made.reset(seed=0)
    assert made.observation_space.contains(obs)


def test_mapf_observation_contents():
    sc = scenario(agents=4)
    env = envs.MAPFEnv(sc, observation_type="MAPF", obs_radius=3)
    obs, info = env.reset(seed=0)
    r = 3
    assert obs["global_obstacles"].shape == (16 + 2 * r, 16 + 2 * r)
    assert np.array_equal(obs["global_obstacles"][r:-r, r:-r] == 0, sc.grid.free)
    assert obs["global_obstacles"][r - 1, r - 1 : 1 - r].all() and not obs["global_obstacles"][0].any()  # the ring
    assert np.array_equal(obs["global_xy"], info["positions"] + r)
    assert np.array_equal(obs["global_target_xy"], np.asarray(sc.goals) + r)
    assert np.array_equal(obs["xy"], np.zeros((4, 2))) and np.array_equal(obs["target_xy"], sc.goals - sc.starts)
    assert obs["step"].tolist() == [0] and obs["active"].all()
    for i, (row, col) in enumerate(obs["global_xy"]):
        window = obs["global_obstacles"][row - r : row + r + 1, col - r : col + r + 1]
        assert np.array_equal(obs["obstacles"][i], window) and obs["agents"][i, r, r] == 1.0
    view = agent_view(obs, 2)
    assert view["global_xy"].shape == (2,) and view["active"].shape == (4,)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), radius=st.integers(0, 4), agents=st.integers(1, 4))
def test_mapf_windows_agree_with_the_reference(seed, radius, agents):
    from conftest import random_scenario

    rng = np.random.default_rng(seed)
    sc = random_scenario(rng, int(rng.integers(2, 9)), int(rng.integers(2, 9)), 0.2, agents)
    padded = padded_obstacles(sc.grid.free, radius)
    positions = np.asarray(sc.starts, dtype=np.int64)
    active = rng.random(len(positions)) < 0.7
    size = 2 * radius + 1
    obstacles, windows = (np.zeros((len(positions), size, size), np.float32) for _ in range(2))
    mapf_windows(padded, positions, active, radius, obstacles, windows)
    expected = reference_mapf_windows(padded, positions, active, radius)
    assert np.array_equal(obstacles, expected[0]) and np.array_equal(windows, expected[1])


def test_parallel_env_mapf_observations_pass_the_api_test():
    from pettingzoo.test import parallel_api_test

    parallel_api_test(envs.MAPFParallelEnv(scenario(), observation_type="MAPF"), num_cycles=30)
    with pytest.raises(ObservationError, match="unknown observation_type"):
        envs.MAPFEnv(scenario(), observation_type="pomapf")  # the names are POGEMA's, case and all


# --- the loops we do not own -----------------------------------------------------------------------


def test_a_plain_gymnasium_loop_with_wrappers_plays_dagger_mamcts():
    from gymnasium.wrappers import RecordEpisodeStatistics, TimeLimit

    sc = envs.load_suite("cooperative-16x16")[0].first(8)
    env = RecordEpisodeStatistics(TimeLimit(envs.MAPFEnv(sc, observation_type="MAPF"), max_episode_steps=64))
    agent = hybrid.make_agent("dagger_mamcts:iterations=40", seed=0)
    obs, info = env.reset(seed=0)
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(agent.act(obs))
        done = terminated or truncated
    assert "episode" in info and info["metrics"]["ISR"] > 0.5
    plain = hybrid.make_agent("dagger_mamcts:iterations=40", seed=0)
    assert play_env(plain, sc, EnvSettings(), seed=0)[-1].tolist() == info["positions"].tolist()


def test_stable_baselines3_evaluate_policy_runs_an_agent():
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    sc = scenario(agents=6)
    settings = EnvSettings(collision="soft", max_episode_steps=20)
    agent = hybrid.make_agent("pibt", seed=0, settings=settings)
    env = Monitor(envs.MAPFEnv(sc, observation_type="MAPF", **settings.env_kwargs()))
    env.reset(seed=7)  # DummyVecEnv resets it again without a seed: the generator goes on from here
    rewards, lengths = evaluate_policy(agent, env, n_eval_episodes=2, return_episode_rewards=True)
    assert len(rewards) == 2 and all(0 < r <= 1.0 + 1e-9 for r in rewards) and all(1 <= k <= 20 for k in lengths)
    actions, state = agent.predict(envs.MAPFEnv(sc, observation_type="MAPF", **settings.env_kwargs()).reset(seed=0)[0])
    assert actions.shape == (6,) and state is None


@pytest.mark.parametrize("name", ALGORITHMS)
@pytest.mark.parametrize("on_target", ["finish", "nothing"])
def test_act_parallel_drives_the_pettingzoo_env(name, on_target):
    settings = EnvSettings(on_target=on_target, max_episode_steps=24)  # long enough for agents to leave
    sc = scenario(agents=5)
    reference = play_env(hybrid.make_agent(spec(name, 16), seed=2, settings=settings), sc, settings, seed=3)
    agent = hybrid.make_agent(spec(name, 16), seed=2, settings=settings)
    env = envs.MAPFParallelEnv(sc, observation_type="MAPF", **settings.env_kwargs())
    observations, infos = env.reset(seed=3)
    positions = []
    left = False
    while env.agents:  # the dict step returns goes straight back, as a PettingZoo loop writes it
        observations, _, terminations, _, infos = env.step(agent.act_parallel(observations))
        positions.append(env.env.state.positions.copy())
        left |= bool(env.agents) and any(terminations.values())
    assert len(positions) == len(reference) and all(np.array_equal(a, b) for a, b in zip(positions, reference))
    if name == "pibt" and on_target == "finish":
        assert left  # the case where the dict holds an agent that has just left


# --- bad input ----------------------------------------------------------------------------------------


def test_bad_observations_get_one_line_errors():
    sc = scenario(agents=4)
    agent = hybrid.make_agent("pibt")
    env = envs.MAPFEnv(sc, observation_type="MAPF")
    obs, _ = env.reset(seed=0)
    cases = [
        (envs.MAPFEnv(sc).reset(seed=0)[0], "'default' local view has no global map"),
        (42, "expected a MAPF observation"),
        ({"obstacles": obs["obstacles"]}, "lacks global_obstacles, global_xy, global_target_xy"),
        ({**obs, "global_xy": obs["global_xy"][:3]}, r"global_xy must have shape \(4, 2\)"),
        ({**obs, "global_xy": obs["global_xy"] * 0}, "agent 0 is at .* not a free cell"),
        ({**obs, "global_obstacles": obs["global_obstacles"][2:-2, 2:-2]}, "no ring of obstacles"),
        ({**obs, "active": np.ones(3, dtype=bool)}, r"active must be \(4,\) flags"),
        ({**obs, "step": np.array([65])}, "past the step limit 64"),
    ]
    for bad, message in cases:
        agent.reset()
        with pytest.raises(ObservationError, match=message) as caught:
            agent.act(bad)
        assert "\n" not in str(caught.value)
    other_radius = envs.MAPFEnv(sc, observation_type="MAPF", obs_radius=3).reset(seed=0)[0]
    with pytest.raises(ObservationError, match="not of obs_radius=5"):
        agent.act(other_radius)
    with pytest.raises(PolicyError, match="act_parallel"):
        agent.act(envs.MAPFParallelEnv(sc))


def test_an_observation_of_another_env_mid_episode_is_refused():
    agent = hybrid.make_agent("pibt")
    first = envs.MAPFEnv(scenario(index=1, agents=4), observation_type="MAPF")
    obs, _ = first.reset(seed=0)
    obs, *_ = first.step(agent.act(obs))
    for other, message in [(scenario(index=2, agents=4), "another map"), (scenario(index=1, agents=3), "3 agents")]:
        env = envs.MAPFEnv(other, observation_type="MAPF")
        stranger, _ = env.reset(seed=0)
        stranger, *_ = env.step(np.zeros(other.num_agents, dtype=np.int64))
        with pytest.raises(ObservationError, match=message):
            agent.act(stranger)
        agent.act(obs)  # the episode it was playing goes on
    agent.act(envs.MAPFEnv(scenario(index=2), observation_type="MAPF").reset(seed=0)[0])  # a new episode: fine


def test_an_agent_refuses_an_env_of_other_rules():
    soft = EnvSettings(collision="soft")
    agent = hybrid.make_agent("subgoal_mamcts:iterations=8", settings=soft)
    assert agent.settings == soft
    env = envs.MAPFEnv(scenario())
    env.reset(seed=0)
    with pytest.raises(RulesError, match="collision='soft'.*collision='random_priority'.*settings=env.settings"):
        agent.act(env)


def test_predict_refuses_a_batch_of_several_envs():
    agent = hybrid.make_agent("pibt")
    obs, _ = envs.MAPFEnv(scenario(agents=4), observation_type="MAPF").reset(seed=0)
    batch = {key: np.stack([value, value]) for key, value in obs.items()}
    with pytest.raises(PolicyError, match="batch of 2"):
        agent.predict(batch)
    one = {key: value[None] for key, value in obs.items()}
    actions, _ = agent.predict(one, episode_start=np.array([True]))
    assert actions.shape == (1, 4)


@pytest.mark.parametrize("name", ALGORITHMS)
def test_every_agent_pickles_and_deep_copies_mid_episode(name):
    import copy
    import pickle

    env = envs.MAPFEnv(scenario(agents=5), observation_type="MAPF")
    obs, _ = env.reset(seed=0)
    agent = hybrid.make_agent(spec(name, 16), seed=2)
    obs, *_ = env.step(agent.act(obs))
    copies = [pickle.loads(pickle.dumps(agent)), copy.deepcopy(agent)]
    expected = agent.act(obs)
    assert all(np.array_equal(other.act(obs), expected) for other in copies)


def test_a_state_from_outside_an_env_is_checked_before_any_kernel():
    import types

    from envs.state import StateError

    env = envs.MAPFEnv(scenario(agents=4))
    env.reset(seed=0)
    state = env.get_state()
    state.positions[0] = (-5, 99)  # a kernel indexing with this would read or write out of bounds
    duck = types.SimpleNamespace(world=env.world, get_state=lambda: state, obs_radius=5)
    for name in ALGORITHMS:
        with pytest.raises(StateError, match=r"agent 0's position \(-5, 99\) is not a free cell"):
            hybrid.make_agent(spec(name, 8)).act(duck)
    with pytest.raises(hybrid.SearchInputError, match="not a free cell"):
        hybrid.search(env.world, state, hybrid.SearchConfig(iterations=4), envs.random.new_rng(0))


# --- an agent does not depend on what ran before it (issue 25, item 10) ---------------------------------

POGEMA_SETTINGS = EnvSettings("soft", "nothing", 16, 5)


def pogema_like(size: int = 10) -> envs.Scenario:
    """POGEMA's own map and placement for the issue's GridConfig seed, made small."""
    return envs.pogema_scenario(size=size, density=0.3, num_agents=5, seed=59689)


def pogemas_own_list(obs) -> list[dict]:
    """What POGEMA 1.4.0 gives: per-agent dicts without our active and step, cells as tuples of ints."""
    return [
        {
            k: (tuple(int(x) for x in v) if k.endswith("xy") else v)
            for k, v in view.items()
            if k not in ("active", "step")
        }
        for view in pogema_list(obs)
    ]


def play_scribbled(agent, sc: envs.Scenario, view, reset: bool = True) -> list[np.ndarray]:
    """Joint actions of an episode in which the caller then writes into every array the agent returned, as
    POGEMA's soft collisions write 0 into the action list it is given for a refused move."""
    env = envs.MAPFEnv(sc, observation_type="MAPF", **POGEMA_SETTINGS.env_kwargs())
    obs, _ = env.reset(seed=0)
    if reset:
        agent.reset()
    out, done = [], False
    while not done:
        action = agent.act(view(obs))
        out.append(action.copy())
        obs, _, terminated, truncated, _ = env.step(action.copy())
        action[:] = 0
        done = terminated or truncated
    return out


CHEAP_LNS = {"lacam_lns": "lacam_lns:refine=20,anytime_work=2000"}  # the anchored presets' own LNS cannot be cut
# classic_guided_mamcts is classic_mamcts (one AnchoredPlanner) with another order inside LaCAM: one of them is enough
ANCHORED = [name for name in ALGORITHMS if name in hybrid.PRESETS and hybrid.PRESETS[name].anchor is not None]


@pytest.mark.parametrize(
    "name",
    [
        pytest.param(name, marks=pytest.mark.slow) if name in ANCHORED else name
        for name in ALGORITHMS
        if name != "classic_guided_mamcts"
    ],
)
def test_an_agent_on_pogemas_lists_does_not_depend_on_what_ran_before(name):
    label = CHEAP_LNS.get(name, spec(name, 16))
    make = lambda: hybrid.make_agent(label, seed=0, settings=POGEMA_SETTINGS)  # noqa: E731
    y, x = pogema_like(), scenario(agents=5)
    fresh = play_scribbled(make(), y, pogemas_own_list)
    used = make()
    play_scribbled(used, x, lambda obs: obs)  # another episode first, on our env's joint form
    runs = {
        "the same agent after another episode, without reset()": play_scribbled(used, y, pogemas_own_list, False),
        "a new agent after another agent's episode": play_scribbled(make(), y, pogemas_own_list),
    }
    for label, actions in runs.items():
        assert len(actions) == len(fresh) and all(np.array_equal(a, b) for a, b in zip(actions, fresh)), label


@pytest.mark.slow
def test_an_episode_in_a_fresh_process_equals_one_after_other_episodes():
    """The issue's case, small: a fresh interpreter plays POGEMA's list as this one does after other runs."""
    import json
    import subprocess
    import sys

    code = (
        "import json, tests.test_agents as t, hybrid\n"
        "agent = hybrid.make_agent(t.spec('subgoal_mamcts_plus', 16), seed=0, settings=t.POGEMA_SETTINGS)\n"
        "print(json.dumps([a.tolist() for a in t.play_scribbled(agent, t.pogema_like(), t.pogemas_own_list)]))\n"
    )
    here = hybrid.make_agent(spec("subgoal_mamcts_plus", 16), seed=0, settings=POGEMA_SETTINGS)
    play_scribbled(here, scenario(agents=5), lambda obs: obs)
    expected = [a.tolist() for a in play_scribbled(here, pogema_like(), pogemas_own_list)]
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert json.loads(done.stdout.strip().splitlines()[-1]) == expected
