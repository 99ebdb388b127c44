"""Our MAPF observation is POGEMA 1.4.0's, and our agents act on POGEMA's own observation list as on our env.

The observations were recorded from POGEMA itself (tests/data/POGEMA_OBSERVATIONS.md and the script beside
it); each episode is replayed in `MAPFEnv` with the recorded actions, so both are in the same state.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import envs
import hybrid
from envs.mapf_observation import POGEMA_KEYS, pogema_list
from envs.settings import EnvSettings

DATA = Path(__file__).parent / "data" / "pogema_mapf_observations.json"


@pytest.fixture(scope="module")
def episodes() -> list[dict]:
    return json.loads(DATA.read_text())["episodes"]


def settings_of(episode: dict) -> EnvSettings:
    gc = episode["grid_config"]
    return EnvSettings(gc["collision_system"], gc["on_target"], gc["max_episode_steps"], gc["obs_radius"])


def replay(episode: dict):
    """(our env after each record's state, POGEMA's observation list of that record), record by record."""
    sc = envs.Scenario(envs.Grid(np.array(episode["obstacles"]) == 0), episode["starts"], episode["goals"])
    env = envs.MAPFEnv(sc, observation_type="MAPF", **settings_of(episode).env_kwargs())
    ours, _ = env.reset(seed=0)
    global_obstacles = np.array(episode["global_obstacles"], dtype=np.float64)
    for record in episode["steps"]:
        theirs = [as_pogema(view, global_obstacles) for view in record["obs"]]
        yield env, ours, theirs, record
        if record["action"] is not None:  # None: the episode's last observation
            ours, *_ = env.step(np.array(record["action"], dtype=np.int64))


def as_pogema(view: dict, global_obstacles: np.ndarray) -> dict:
    """One agent's recorded dict as POGEMA returns it: float32 windows, the shared float64 map, tuples."""
    out = {key: tuple(view[key]) for key in ("xy", "target_xy", "global_xy", "global_target_xy")}
    out["obstacles"] = np.array(view["obstacles"], dtype=np.float32)
    out["agents"] = np.array(view["agents"], dtype=np.float32)
    out["global_obstacles"] = global_obstacles
    return out


def test_the_recording_covers_the_rules(episodes):
    seen = {(e["grid_config"]["collision_system"], e["grid_config"]["on_target"]) for e in episodes}
    assert seen == {("priority", "finish"), ("priority", "nothing"), ("soft", "finish"), ("soft", "nothing")}
    assert {e["grid_config"]["obs_radius"] for e in episodes} == {3, 5}


def test_our_mapf_observation_is_pogemas(episodes):
    hidden = set()  # POGEMA's soft collisions can leave an agent out of the agents channel for one step
    for episode in episodes:
        for _, ours, theirs, record in replay(episode):
            views = pogema_list(ours)
            assert [bool(a) for a in ours["active"]] == [info["is_active"] for info in record["infos"]]
            for i, (mine, pogema) in enumerate(zip(views, theirs)):
                where = f"seed {episode['grid_config']['seed']} t={record['t']} agent {i}"
                for key in POGEMA_KEYS:
                    if key != "agents":
                        assert np.array_equal(mine[key], np.asarray(pogema[key])), f"{where}: {key}"
                        assert np.asarray(mine[key]).dtype == np.asarray(pogema[key]).dtype or key.endswith("xy")
                if not np.array_equal(mine["agents"], pogema["agents"]):
                    assert episode["grid_config"]["collision_system"] == "soft", where
                    assert (mine["agents"] - pogema["agents"] >= 0).all(), where  # only cells POGEMA forgot
                    hidden.add((episode["grid_config"]["seed"], record["t"]))
    assert hidden == {(7005, 4), (7005, 6), (7006, 7)}  # the three steps POGEMA_OBSERVATIONS.md lists


@pytest.mark.parametrize(
    "name", ["random", "astar", "pibt", "learned", "subgoal_mamcts_plus:iterations=24", "dagger_mamcts:iterations=24"]
)
def test_agents_act_on_pogemas_observations_as_on_our_env(episodes, name):
    for episode in episodes:
        settings = settings_of(episode)
        on_pogema = hybrid.make_agent(name, seed=1, settings=settings)  # reads POGEMA's list: no step, no flags
        on_env = hybrid.make_agent(name, seed=1, settings=settings)
        for env, _, theirs, record in replay(episode):
            if record["action"] is None:
                break
            expected = on_env.act(env)
            got = on_pogema.act(theirs)
            assert np.array_equal(got, expected), f"{name}, seed {episode['grid_config']['seed']}, t={record['t']}"
