"""`EnvSettings` is the one carrier of an episode's rules, and POGEMA's `GridConfig` fields build the same episode."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from envs import EnvSettings, MAPFEnv
from envs.errors import ScenarioError, SettingsError

RULES = EnvSettings(collision="soft", on_target="nothing", max_episode_steps=40, obs_radius=3)


def _scenario() -> envs.Scenario:
    return envs.pogema_scenario(size=10, density=0.3, num_agents=6, seed=3)


def _positions(env: MAPFEnv, steps: int = 12) -> list[list[list[int]]]:
    env.reset(seed=7)
    rng = np.random.default_rng(0)
    out = []
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(rng.integers(0, 5, env.num_agents))
        out.append(info["positions"].tolist())
        if terminated or truncated:
            break
    return out


def test_every_env_keeps_the_settings_object_whole_and_derives_the_world_codes_from_it():
    sc = _scenario()
    made = [
        MAPFEnv(sc, settings=RULES),
        gymnasium.make("MAPF-v0", scenario=sc, settings=RULES).unwrapped,
        envs.MAPFParallelEnv(sc, settings=RULES).env,
    ]
    for env in made:
        assert env.settings is RULES
        assert (env.world.collision, env.world.on_target) == RULES.codes == (2, 1)
        assert (env.collision, env.on_target, env.max_episode_steps, env.obs_radius) == ("soft", "nothing", 40, 3)
    assert envs.MAPFParallelEnv(sc, settings=RULES).settings is RULES


def test_the_loose_keywords_are_a_shim_for_the_same_settings_and_episode():
    sc = _scenario()
    loose = MAPFEnv(sc, "soft", "nothing", 40, 3)
    assert loose.settings == RULES
    assert _positions(loose) == _positions(MAPFEnv(sc, settings=RULES))
    assert MAPFEnv(sc, on_target="nothing").settings == EnvSettings(on_target="nothing")  # unset ones: the paper's
    assert MAPFEnv(sc).settings == envs.PAPER_SETTINGS


@pytest.mark.parametrize(
    "kwargs",
    [
        {"settings": RULES, "collision": "soft"},
        {"settings": RULES, "max_episode_steps": 40},
        {"settings": {"collision": "soft"}},
        {"settings": "soft"},
    ],
)
def test_both_forms_or_a_settings_of_another_type_are_refused_in_one_line(kwargs):
    with pytest.raises(SettingsError) as info:
        MAPFEnv(_scenario(), **kwargs)
    assert "\n" not in str(info.value)


_ANY = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**80), max_value=2**80),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.sampled_from(["soft", "priority", "random_priority", "finish", "nothing", "restart"]),
    st.lists(st.integers(), max_size=2),
)


@settings(max_examples=300, deadline=None)
@given(collision=_ANY, on_target=_ANY, steps=_ANY, radius=_ANY)
def test_settings_of_any_values_are_valid_or_one_line_settings_errors(collision, on_target, steps, radius):
    try:
        made = EnvSettings(collision, on_target, steps, radius)
    except SettingsError as error:
        assert "\n" not in str(error)
        return
    assert made.collision in ("soft", "priority", "random_priority")
    assert made.on_target in ("finish", "nothing", "restart")
    assert type(made.max_episode_steps) is int and 1 <= made.max_episode_steps <= 2**62
    assert type(made.obs_radius) is int and 0 <= made.obs_radius <= 2**62


def test_from_pogema_plays_every_recorded_pogema_episode(pogema_cases):
    for case in pogema_cases:
        config = case["config"]
        env = MAPFEnv.from_pogema(
            size=config["size"],
            density=config["density"],
            num_agents=config["num_agents"],
            seed=config["seed"],
            collision_system=case["collision"],
            on_target=case["on_target"],
            max_episode_steps=64,
            obs_radius=5,
        )
        assert env.settings == EnvSettings(case["collision"], case["on_target"], 64, 5)
        assert (~env.scenario.grid.free).astype(int).tolist() == case["obstacles"]
        assert env.scenario.starts.tolist() == case["starts"] and env.scenario.goals.tolist() == case["goals"]
        env.reset(seed=0)
        for t, joint in enumerate(case["actions"]):
            _, _, _, _, info = env.step(joint)
            assert info["positions"].tolist() == case["positions"][t]
            assert info["active"].tolist() == case["active"][t]


def test_from_pogema_reads_pogemas_defaults_maps_letters_and_dict_form():
    env = MAPFEnv.from_pogema(seed=0)  # GridConfig(seed=0): 8x8, density 0.3, one agent, priority, finish, 64, r 5
    assert env.scenario == envs.pogema_scenario(size=8, density=0.3, num_agents=1, seed=0)
    assert env.settings == EnvSettings("priority", "finish", 64, 5) and env.observation_type == "default"
    lettered = MAPFEnv.from_pogema(map=".a..\n.#A.\nb..B", observation_type="MAPF")
    assert lettered.scenario.starts.tolist() == [[0, 1], [2, 0]]
    assert lettered.scenario.goals.tolist() == [[1, 2], [2, 3]]
    assert lettered.observation_type == "MAPF"
    rows = MAPFEnv.from_pogema(map=[[0, 0, 1], [0, 0, 0]], agents_xy=[[0, 0]], targets_xy=[[1, 2]])
    assert rows.scenario.grid.free.tolist() == [[True, True, False], [True, True, True]]
    placed = MAPFEnv.from_pogema(map="....\n.#..\n....", num_agents=2, seed=4)
    assert placed.scenario == envs.pogema_scenario(grid=envs.Grid.from_string("....\n.#..\n...."), num_agents=2, seed=4)
    as_dict = {"FREE": 0, "OBSTACLE": 1, "persistent": False, "map_name": None, "integration": None, "seed": 0}
    assert MAPFEnv.from_pogema(**as_dict).scenario == env.scenario


@pytest.mark.parametrize(
    "fields, error",
    [
        ({}, ScenarioError),  # seed=None: a new map at every reset
        ({"seed": 1, "collision_system": "block_both"}, ScenarioError),
        ({"seed": 1, "colision_system": "soft"}, ScenarioError),
        ({"seed": 1, "persistent": True}, ScenarioError),
        ({"seed": 1, "max_episode_steps": 1e24}, SettingsError),
        ({"seed": 1, "on_target": "teleport"}, SettingsError),
        ({"map": ".a.\n..."}, ScenarioError),  # an agent without its target
        ({"seed": 1, "agents_xy": [[0, 0]]}, ScenarioError),
    ],
)
def test_from_pogema_refuses_what_it_cannot_play_in_one_line(fields, error):
    with pytest.raises(error) as info:
        MAPFEnv.from_pogema(**fields)
    assert "\n" not in str(info.value)
