"""Our POMAPF observation is POGEMA 1.4.0's: keys, dtypes, shapes and contents, in every on_target mode.

The observations were recorded from POGEMA itself (tests/data/POGEMA_POMAPF.md and the script beside it); each
episode is replayed in `MAPFEnv.from_pogema` and in `MAPFParallelEnv` with the recorded actions, so all three are
in the same state at every step.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from envs.env import MAPFEnv
from envs.pomapf_observation import POMAPF_KEYS, POMAPFObserver, pomapf_list, reference_pomapf

DATA = json.loads((Path(__file__).parent / "data" / "pogema_pomapf_observations.json").read_text())
EPISODES = DATA["episodes"]


def _ids(episode: dict) -> str:
    gc = episode["grid_config"]
    return f"{gc['seed']}-{gc['on_target']}-{gc['collision_system']}-r{gc['obs_radius']}"


def unpack(text: str, radius: int) -> np.ndarray:
    """A recorded window (hex of its bits) as POGEMA's float32 array."""
    size = 2 * radius + 1
    bits = np.unpackbits(np.frombuffer(bytes.fromhex(text), dtype=np.uint8))[: size * size]
    return bits.reshape(size, size).astype(np.float32)


def pogema_views(record: dict, radius: int) -> list[dict]:
    """One record's per-agent dicts as POGEMA returned them: float32 windows, tuples of ints."""
    return [
        {"obstacles": unpack(o, radius), "agents": unpack(a, radius), "xy": tuple(xy), "target_xy": tuple(t)}
        for o, a, xy, t in record["obs"]
    ]


def replay(episode: dict):
    """(our joint observation, PettingZoo's views, POGEMA's views, our info, the record) for each record."""
    config = episode["grid_config"]
    radius = config["obs_radius"]
    env = MAPFEnv.from_pogema(**config)
    parallel = envs.MAPFParallelEnv(env.scenario, settings=env.settings, observation_type="POMAPF")
    ours, info = env.reset(seed=0)
    views, _ = parallel.reset(seed=0)
    for record in episode["steps"]:
        yield ours, views, pogema_views(record, radius), info, record
        if record["action"] is not None:
            actions = [int(a) for a in record["action"]]
            ours, _, _, _, info = env.step(np.array(actions))
            views, *_ = parallel.step({name: actions[int(name.split("_")[1])] for name in parallel.agents})


def test_the_recording_covers_the_rules():
    seen = {(e["grid_config"]["collision_system"], e["grid_config"]["on_target"]) for e in EPISODES}
    assert seen == {(c, t) for c in ("priority", "soft") for t in ("finish", "nothing", "restart")}
    assert {e["grid_config"]["obs_radius"] for e in EPISODES} == {2, 3, 4, 5}
    assert sum("map" in e["grid_config"] for e in EPISODES) == 4  # agents placed on the border and in corners
    assert DATA["info"]["observation_space_keys"] == sorted(POMAPF_KEYS)
    for episode in EPISODES:
        types = episode["observation_types"]
        size = 2 * episode["grid_config"]["obs_radius"] + 1
        assert types["obstacles"] == types["agents"] == [f"ndarray float32 ({size}, {size})"]
        assert set(types["xy"]) | set(types["target_xy"]) <= {"tuple[int, int]", "tuple[int64, int64]"}


@pytest.mark.parametrize("episode", EPISODES, ids=_ids)
def test_our_pomapf_observation_is_pogemas(episode):
    """Every key of every agent at every step, in the joint form, POGEMA's list and PettingZoo's dicts. The one
    difference: under soft collisions POGEMA's `agents` layer can miss an agent that moved onto a cell a
    higher-index agent left in the same step (POGEMA_OBSERVATIONS.md); each such cell is checked to be one."""
    seed, soft = episode["grid_config"]["seed"], episode["grid_config"]["collision_system"] == "soft"
    radius = episode["grid_config"]["obs_radius"]
    before = None
    for t, (ours, views, theirs, info, record) in enumerate(replay(episode)):
        assert set(ours) == set(POMAPF_KEYS)
        assert "".join("1" if a else "0" for a in info["active"]) == record["active"]
        for i, (mine, pogema) in enumerate(zip(pomapf_list(ours), theirs)):
            where = f"seed {seed} t={t} agent {i}"
            assert list(mine) == list(POMAPF_KEYS)
            for key in ("obstacles", "xy", "target_xy"):
                assert np.array_equal(mine[key], np.asarray(pogema[key])), f"{where}: {key}"
            assert mine["obstacles"].dtype == mine["agents"].dtype == np.float32
            assert mine["xy"].dtype == mine["target_xy"].dtype == np.int64
            if not np.array_equal(mine["agents"], pogema["agents"]):
                assert soft, where
                for dr, dc in np.argwhere(mine["agents"] != pogema["agents"]):
                    cell = info["positions"][i] + (dr - radius, dc - radius)
                    assert mine["agents"][dr, dc] == 1 and _left_unmarked(cell, before, info), where
            name = f"agent_{i}"
            if name in views:  # PettingZoo drops finished agents; the others see what the joint form shows
                assert set(views[name]) == set(POMAPF_KEYS)
                for key in POMAPF_KEYS:
                    assert np.array_equal(views[name][key], mine[key]), f"{where}: PettingZoo's {key}"
        before = info["positions"]


def _left_unmarked(cell: np.ndarray, before: np.ndarray | None, info: dict) -> bool:
    """Whether POGEMA's soft collisions leave `cell` out of its agents layer: active agent k moved onto it in the
    step from `before` to `info["positions"]` while a higher-index agent moved off it (POGEMA clears the cell k
    marked)."""
    after = info["positions"]
    if before is None:
        return False
    standing = np.flatnonzero((after == cell).all(axis=1) & info["active"])
    if len(standing) != 1 or (before[standing[0]] == cell).all():
        return False
    k = standing[0]
    return any((before[j] == cell).all() and not (after[j] == cell).all() for j in range(k + 1, len(after)))


@pytest.mark.parametrize("on_target", ["finish", "nothing", "restart"])
def test_the_observation_space_holds_every_observation(on_target):
    from gymnasium.utils.env_checker import check_env
    from pettingzoo.test import parallel_api_test

    scenario = envs.pogema_scenario(size=7, density=0.2, num_agents=6, seed=3)
    rules = envs.EnvSettings(collision="soft", on_target=on_target, max_episode_steps=12, obs_radius=2)
    env = MAPFEnv(scenario, settings=rules, observation_type="POMAPF")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(12):
        assert env.observation_space.contains(obs)
        obs, *_, truncated, _ = env.step(rng.integers(0, 5, env.num_agents))
    parallel_api_test(envs.MAPFParallelEnv(scenario, settings=rules, observation_type="POMAPF"), num_cycles=12)


def test_from_pogema_gives_pomapf_and_future_goals_need_mapf():
    env = MAPFEnv.from_pogema(size=6, num_agents=3, seed=1, obs_radius=2, observation_type="POMAPF")
    obs, _ = env.reset(seed=0)
    assert set(obs) == set(POMAPF_KEYS) and obs["obstacles"].shape == (3, 5, 5)
    rules = envs.EnvSettings(on_target="restart", obs_radius=2)
    with pytest.raises(ValueError, match="observation_type='MAPF'"):
        MAPFEnv(env.scenario, settings=rules, observation_type="POMAPF", future_goals=2)


@st.composite
def states(draw):
    """A map, starts, positions (no two active agents on one cell), active flags, goals and a radius."""
    rows, cols = draw(st.integers(1, 8)), draw(st.integers(1, 8))
    free = np.array(draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols))).reshape(rows, cols)
    free.flat[draw(st.integers(0, rows * cols - 1))] = True
    cells = np.argwhere(free)
    n = draw(st.integers(1, len(cells)))
    pick = lambda: cells[draw(st.lists(st.integers(0, len(cells) - 1), min_size=n, max_size=n))]  # noqa: E731
    positions = cells[draw(st.permutations(range(len(cells))))[:n]]
    active = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    return free, pick(), positions.astype(np.int64), active, pick(), draw(st.integers(0, 5))


@settings(max_examples=120, deadline=None)
@given(states())
def test_compiled_pomapf_equals_the_reference(state):
    """The compiled joint form equals the plain per-agent, per-cell reference on any map, team and radius."""
    free, starts, positions, active, goals, radius = state
    joint = POMAPFObserver(free, starts, radius).joint(positions, active, goals)
    for mine, expected in zip(pomapf_list(joint), reference_pomapf(free, starts, positions, active, goals, radius)):
        for key in POMAPF_KEYS:
            assert mine[key].dtype == expected[key].dtype and np.array_equal(mine[key], expected[key]), key
