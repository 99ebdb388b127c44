"""train.single_agent: the single-agent Gymnasium view passes both checkers, is seeded, rewards arrival and
shaping, keeps off the suites' seeds, and lives in train (importing it registers "MAPFSingleAgent-v0")."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest

import envs
import train
from train.single_agent import ENV_ID, SingleAgentMAPFEnv

SMALL = dict(size=(8, 10), num_agents=(2, 4))


def test_registered_on_import_and_no_longer_in_envs():
    assert (
        ENV_ID == "MAPFSingleAgent-v0" and gymnasium.spec(ENV_ID).entry_point == "train.single_agent:SingleAgentMAPFEnv"
    )
    assert not hasattr(envs, "SingleAgentMAPFEnv") and "train.single_agent" in (train.__doc__ or "")
    code = (
        "import gymnasium, envs; assert 'MAPFSingleAgent-v0' not in gymnasium.registry; "
        "env = gymnasium.make('train.single_agent:MAPFSingleAgent-v0'); print(type(env.unwrapped).__module__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "train.single_agent"


def test_view_passes_both_checkers_without_warnings():
    pytest.importorskip("stable_baselines3")
    from gymnasium.utils.env_checker import check_env as gymnasium_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(SingleAgentMAPFEnv(**SMALL))
        made = gymnasium.make(ENV_ID, **SMALL)  # a spec lets gymnasium check the render modes too
        gymnasium_check_env(made.unwrapped)
    assert [str(w.message) for w in caught] == []


def test_spaces_hold_the_learning_agents_features():
    from policies.features import agent_features

    env = SingleAgentMAPFEnv(**SMALL)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs) and obs["obs"].shape == (3 * 11 * 11,)
    full, extra, legal = agent_features(env.env.world, env.env.state, 5)
    i = info["agent"]
    assert np.array_equal(obs["obs"].reshape(3, 11, 11), full[i]) and np.array_equal(obs["extra"], extra[i])
    assert np.array_equal(obs["legal"].astype(bool), legal[i])
    assert info["scenario_seed"] >= 1_000_000


def episode(env: SingleAgentMAPFEnv, seed: int, actions: np.ndarray) -> list:
    obs, info = env.reset(seed=seed)
    trace = [(obs["obs"].tobytes(), obs["extra"].tobytes(), info["agent"], info["scenario_seed"])]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(int(a))
        trace.append((obs["obs"].tobytes(), reward, terminated, truncated, info["step"]))
        if terminated or truncated:
            break
    return trace


def test_same_seed_same_episode():
    actions = np.random.default_rng(0).integers(0, 5, size=64)
    first = episode(SingleAgentMAPFEnv(**SMALL), 11, actions)
    again = episode(SingleAgentMAPFEnv(**SMALL), 11, actions)
    assert first == again
    assert episode(SingleAgentMAPFEnv(**SMALL), 12, actions)[0] != first[0]


def test_arrival_terminates_with_reward_one_and_timeout_truncates():
    env = SingleAgentMAPFEnv(size=(8, 8), num_agents=(1, 1), density=(0.1, 0.1))
    obs, _ = env.reset(seed=0)
    total, terminated, truncated = 0.0, False, False
    while not (terminated or truncated):  # follow the "closer" features: the shortest path
        action = int(np.argmax(obs["extra"][3:8]))
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
    assert terminated and not truncated and total == 1.0 and info["is_success"] is True
    with pytest.raises(RuntimeError):
        env.step(0)
    env.reset(seed=0)
    for t in range(64):  # waiting forever: truncated at the env's step limit, no reward
        _, reward, terminated, truncated, info = env.step(0)
        assert reward == 0.0 and not terminated and truncated == (t == 63)
    assert info["is_success"] is False


def test_illegal_move_is_a_wait_and_shaping_rewards_progress():
    env = SingleAgentMAPFEnv(size=(8, 8), num_agents=(1, 1), shaping=0.1)
    seed = next(s for s in range(100) if not env.reset(seed=s)[0]["legal"].all())  # a start beside a wall
    obs, _ = env.reset(seed=seed)
    illegal = np.flatnonzero(obs["legal"] == 0)
    before = env.env.state.positions[env.agent].copy()
    _, reward, *_ = env.step(int(illegal[0]))
    assert np.array_equal(env.env.state.positions[env.agent], before) and reward == 0.0
    obs, _ = env.reset(seed=seed)
    _, reward, *_ = env.step(int(np.argmax(obs["extra"][3:8])))
    assert reward == pytest.approx(0.1)


def test_fixed_scenarios_and_suite_seeds_refused():
    scenario = envs.pogema_scenario(size=8, density=0.2, num_agents=3, seed=5000)
    env = SingleAgentMAPFEnv([scenario])
    _, info = env.reset(seed=0)
    assert info["scenario"] == scenario.name and info["scenario_seed"] is None
    for bad in (0, 1999):
        with pytest.raises(ValueError, match=r"overlaps the .* suite's seeds"):
            SingleAgentMAPFEnv(seed_start=bad)
