"""MAPFEnv: Gymnasium's checker, POGEMA's recorded metrics, seeding, snapshots, errors, observations."""

from __future__ import annotations

import re
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs.validate import validate_episode
from tests.conftest import random_scenario

CORRIDOR = envs.Scenario(envs.Grid.from_string("....\n.#..\n...."), [(0, 0), (2, 3)], [(2, 3), (0, 0)])


@pytest.mark.parametrize("collision", ["random_priority", "priority", "soft"])
@pytest.mark.parametrize("on_target", ["finish", "nothing"])
def test_gymnasium_check_env_passes_without_warnings(collision, on_target):
    for mode in ("ansi", "rgb_array"):
        env = gymnasium.make(
            "MAPF-v0",
            scenario=CORRIDOR,
            collision=collision,
            on_target=on_target,
            render_mode=mode,
            disable_env_checker=True,
        ).unwrapped
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(env, skip_render_check=False)


def _pogema_env(case):
    grid = envs.Grid.from_obstacles(np.array(case["obstacles"]))
    sc = envs.Scenario(grid, case["starts"], case["goals"])
    return envs.MAPFEnv(sc, collision=case["collision"], on_target=case["on_target"], max_episode_steps=64)


def test_env_reproduces_pogema_positions_and_metrics(pogema_cases):
    checked = 0
    for case in pogema_cases:
        env = _pogema_env(case)
        env.reset(seed=0)
        info = {}
        for t, joint in enumerate(case["actions"]):
            _, _, terminated, truncated, info = env.step(joint)
            assert info["positions"].tolist() == case["positions"][t]
            assert info["active"].tolist() == case["active"][t]
            assert (terminated or truncated) == (t == len(case["actions"]) - 1 and case["metrics"] is not None)
        if case["metrics"] is None:
            continue
        ours, theirs = info["metrics"], case["metrics"]
        assert ours["ISR"] == pytest.approx(theirs["ISR"]) and ours["CSR"] == theirs["CSR"]
        if case["on_target"] == "finish":
            assert ours["EL"] == pytest.approx(theirs["ep_length"])
        else:
            assert ours["steps"] == theirs["ep_length"]
            assert ours["makespan"] == theirs["makespan"]
            # POGEMA keeps the start of an agent's last stay on its goal when it leaves on the final
            # step; we count such an agent as not arrived. Both values follow from the positions:
            assert ours["SoC"] == _soc_from_positions(case, pogema_quirk=False)
            assert theirs["SoC"] == _soc_from_positions(case, pogema_quirk=True)
        checked += 1
    assert checked >= 60


def _soc_from_positions(case, pogema_quirk: bool) -> int:
    """Sum over agents of the step since which each stands on its goal (K for the others)."""
    goals, steps = case["goals"], len(case["positions"])
    total = 0
    for i, goal in enumerate(goals):
        since = None
        for t, positions in enumerate(case["positions"], start=1):
            on_goal = positions[i] == goal
            if on_goal and since is None:
                since = t
            elif not on_goal and not (pogema_quirk and t == steps):
                since = None
        total += since if since is not None else steps
    return total


def _random_episode(env, seed, steps=200):
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        _, r, term, trunc, info = env.step(rng.integers(0, 5, env.num_agents))
        out.append((info["positions"].tolist(), info["active"].tolist(), r))
        if term or trunc:
            break
    return out


def test_same_seed_same_episode_and_seeds_matter():
    sc = random_scenario(np.random.default_rng(3), 10, 10, 0.2, 12)
    a, b = envs.MAPFEnv(sc, max_episode_steps=200), envs.MAPFEnv(sc, max_episode_steps=200)
    assert _random_episode(a, 5) == _random_episode(b, 5)
    # the action stream is the same; only the collision rule's random order differs between env seeds
    env = envs.MAPFEnv(sc, max_episode_steps=200)
    outs = {str(_random_episode(env, s)) for s in range(6)}
    assert len(outs) > 1


def test_snapshot_restores_everything_including_randomness():
    sc = random_scenario(np.random.default_rng(4), 8, 8, 0.1, 10)
    env = envs.MAPFEnv(sc, max_episode_steps=100)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(5):
        env.step(rng.integers(0, 5, env.num_agents))
    snap = env.get_state()
    actions = rng.integers(0, 5, (30, env.num_agents))
    first = [env.step(a)[4]["positions"].tolist() for a in actions]
    env.set_state(snap)
    second = [env.step(a)[4]["positions"].tolist() for a in actions]
    assert first == second
    assert snap.step == 5, "get_state must return a copy, not the live state"


def test_rewards_termination_and_metrics_on_a_solved_corridor():
    env = envs.MAPFEnv(envs.Scenario(envs.Grid.from_string("...."), [(0, 0), (0, 3)], [(0, 1), (0, 2)]))
    env.reset(seed=0)
    _, r, term, trunc, info = env.step([4, 3])
    assert r == pytest.approx(1.0) and term and not trunc
    assert info["metrics"] == {"CSR": 1.0, "ISR": 1.0, "EL": 1.0, "makespan": 1, "SoC": 2, "steps": 1}
    with pytest.raises(RuntimeError, match="reset"):
        env.step([0, 0])


def test_truncation_and_metrics_when_nobody_arrives():
    env = envs.MAPFEnv(CORRIDOR, max_episode_steps=3)
    env.reset(seed=0)
    for t in range(3):
        _, r, term, trunc, info = env.step([0, 0])
        assert r == 0 and not term and trunc == (t == 2)
    assert info["metrics"] == {"CSR": 0.0, "ISR": 0.0, "EL": 3.0, "makespan": 3, "SoC": 6, "steps": 3}


def test_nothing_mode_counts_agents_standing_on_goals_at_the_end():
    sc = envs.Scenario(envs.Grid.from_string("...."), [(0, 0), (0, 3)], [(0, 1), (0, 2)])
    env = envs.MAPFEnv(sc, on_target="nothing", max_episode_steps=4)
    env.reset(seed=0)
    env.step([4, 0])  # agent 0 arrives at step 1
    env.step([3, 0])  # ... and leaves again
    assert env.state.active.all()
    *_, term, trunc, info = env.step([4, 3])  # both on their goals from step 3: solved
    assert term and not trunc
    assert info["metrics"]["SoC"] == 6 and info["metrics"]["CSR"] == 1.0 and info["metrics"]["makespan"] == 3


@pytest.mark.parametrize(
    "bad, message",
    [
        ([0], r"expected 2 actions"),
        ([[0, 1]], r"shape"),
        ([0, 5], r"agent 1: action 5"),
        ([-1, 0], r"agent 0: action -1"),
        ([0.5, 1], r"integers"),
        (["a", "b"], r"integers"),
    ],
)
def test_bad_actions_get_clear_errors(bad, message):
    env = envs.MAPFEnv(CORRIDOR)
    env.reset(seed=0)
    with pytest.raises(envs.ActionError, match=message):
        env.step(bad)


def test_bad_options_and_use_before_reset():
    with pytest.raises(ValueError, match="collision"):
        envs.MAPFEnv(CORRIDOR, collision="fast")
    with pytest.raises(ValueError, match="on_target"):
        envs.MAPFEnv(CORRIDOR, on_target="respawn")
    with pytest.raises(ValueError, match="max_episode_steps"):
        envs.MAPFEnv(CORRIDOR, max_episode_steps=0)
    with pytest.raises(ValueError, match="render_mode"):
        envs.MAPFEnv(CORRIDOR, render_mode="human")
    with pytest.raises(TypeError, match="Scenario"):
        envs.MAPFEnv("....")
    with pytest.raises(RuntimeError, match="reset"):
        envs.MAPFEnv(CORRIDOR).step([0, 0])


def _reference_observation(free, goals, positions, active, radius):
    n, size = len(positions), 2 * radius + 1
    out = np.zeros((n, 3, size, size), dtype=np.float32)
    occupied = {tuple(positions[j]) for j in range(n) if active[j]}
    for i, (r, c) in enumerate(positions):
        for dr in range(size):
            for dc in range(size):
                rr, cc = r - radius + dr, c - radius + dc
                inside = 0 <= rr < free.shape[0] and 0 <= cc < free.shape[1]
                out[i, 0, dr, dc] = 0.0 if inside and free[rr, cc] else 1.0
                out[i, 1, dr, dc] = 1.0 if (rr, cc) in occupied else 0.0
        gr = int(np.clip(goals[i][0] - r, -radius, radius))
        gc = int(np.clip(goals[i][1] - c, -radius, radius))
        out[i, 2, radius + gr, radius + gc] = 1.0
    return out


@pytest.mark.parametrize("radius", [0, 1, 5])
def test_observations_match_a_plain_reference(radius):
    sc = random_scenario(np.random.default_rng(radius), 9, 12, 0.25, 7)
    env = envs.MAPFEnv(sc, obs_radius=radius)
    obs, info = env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(20):
        expected = _reference_observation(sc.grid.free, sc.goals, info["positions"], info["active"], radius)
        assert obs.shape == (7, 3, 2 * radius + 1, 2 * radius + 1) and obs.dtype == np.float32
        assert np.array_equal(obs, expected)
        obs, _, term, trunc, info = env.step(rng.integers(0, 5, 7))
        if term or trunc:
            break


def test_render_modes():
    env = envs.MAPFEnv(CORRIDOR, render_mode="ansi")
    env.reset(seed=0)
    assert env.render() == "A...\n.#..\n...B\n"
    env = envs.MAPFEnv(CORRIDOR, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (3 * 16, 4 * 16, 3) and img.dtype == np.uint8


@pytest.mark.parametrize("collision", ["random_priority", "priority", "soft"])
def test_random_episodes_pass_the_validator(collision):
    sc = random_scenario(np.random.default_rng(11), 10, 10, 0.3, 16)
    for on_target in ("finish", "nothing"):
        env = envs.MAPFEnv(sc, collision=collision, on_target=on_target)
        env.reset(seed=2)
        rng = np.random.default_rng(2)
        positions, active = [], []
        while True:
            *_, term, trunc, info = env.step(rng.integers(0, 5, sc.num_agents))
            positions.append(info["positions"])
            active.append(info["active"])
            if term or trunc:
                break
        validate_episode(sc.grid.free, sc.goals, sc.starts, positions, active, env.world.on_target)


def _mid_episode(collision: str = "soft", on_target: str = "finish", index: int = 0) -> envs.MAPFEnv:
    sc = envs.load_suite("cooperative-16x16")[index].first(6)
    env = envs.MAPFEnv(sc, collision=collision, on_target=on_target)
    env.reset(seed=index)
    for a in np.random.default_rng(index).integers(0, 5, (4, 6)):
        env.step(a)
    return env


def _with(state, **changes):
    snap = state.copy()
    for name, value in changes.items():
        setattr(snap, name, value)
    return snap


@pytest.mark.parametrize("collision", ["random_priority", "priority", "soft"])
def test_set_state_refuses_what_this_env_could_not_reach(collision):
    env = _mid_episode(collision)
    good = env.get_state()
    n = env.num_agents
    far = good.positions.copy()
    far[0] = (-1, 3)
    off = good.positions.copy()
    off[1] = (3, 99)
    wall = good.positions.copy()
    wall[2] = tuple(np.argwhere(~env.world.free)[0])
    cases = {
        "EnvState": "not a state",
        "(6, 2) array": _with(good, positions=good.positions[:-1]),
        "kind 'iu'": _with(good, positions=good.positions.astype(float)),
        "off this 16x16 map": _with(good, positions=far),
        "off this": _with(good, positions=off),
        "a blocked cell": _with(good, positions=wall),
        "kind 'b'": _with(good, active=good.active.astype(np.int64)),
        "uint64": _with(good, rng=good.rng.astype(np.uint32)),
        "state.step must be in 0..64": _with(good, step=65),
        "state.step must be an integer": _with(good, step=2.0),
        "exactly the agents that have not arrived": _with(good, active=np.zeros(n, bool)),
    }
    for match, bad in cases.items():
        with pytest.raises(envs.state.StateError, match=re.escape(match)):
            env.set_state(bad)
    env.set_state(good)  # and a valid one is still taken
    assert env.get_state().positions.tolist() == good.positions.tolist()


def test_set_state_refuses_a_state_of_another_map():
    """A state of another map with the same agent count used to crash the soft kernel (exit 139)."""
    maze = envs.MAPFEnv(envs.load_suite("labmaze-15x15")[0].first(6), collision="soft")
    maze.reset(seed=0)
    for index in range(5):
        state = _mid_episode("soft", index=index).get_state()
        with pytest.raises(envs.state.StateError, match="off this 15x15 map|a blocked cell|not on its goal"):
            maze.set_state(state)


def test_set_state_checks_the_on_target_rule_and_shared_cells():
    env = _mid_episode("soft", on_target="nothing")
    good = env.get_state()
    inactive = good.active.copy()
    inactive[0] = False
    with pytest.raises(envs.state.StateError, match="every agent stays active"):
        env.set_state(_with(good, active=inactive))
    crowded = good.positions.copy()
    crowded[1] = crowded[0]
    with pytest.raises(envs.state.StateError, match="share a cell"):
        env.set_state(_with(good, positions=crowded))
    arrived = good.arrival.copy()
    arrived[np.flatnonzero(~np.all(good.positions == env.world.goals, axis=1))[0]] = 1
    with pytest.raises(envs.state.StateError, match="not on its goal"):
        env.set_state(_with(good, arrival=arrived))


@pytest.mark.parametrize("limit, ends_at", [(3, 3), (200, 64)])
def test_gymnasium_make_step_limit_and_the_envs_agree(limit, ends_at):
    import gymnasium

    sc = envs.load_suite("cooperative-16x16")[0]
    env = gymnasium.make("MAPF-v0", scenario=sc, max_episode_steps=limit)  # a TimeLimit of `limit` steps
    env.reset(seed=0)
    steps, done = 0, False
    while not done:
        *_, terminated, truncated, info = env.step(np.zeros(16, dtype=np.int64))
        steps, done = steps + 1, terminated or truncated
    assert steps == ends_at and info["metrics"]["steps"] == ends_at  # whichever limit is smaller ends it
    assert info["metrics"]["ISR"] == 0.0 and info["metrics"]["makespan"] == ends_at
