"""Lifelong MAPF (`on_target="restart"`): POGEMA 1.4.0's rule step for step, its goal draws, and the state."""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs import EnvSettings, Grid, MAPFEnv, Scenario
from envs.errors import ScenarioError
from envs.lifelong import (
    DRAW_COMPONENT,
    DRAW_LISTED,
    GoalPool,
    bounded_below,
    draw_next_goals,
    pack_generator,
    pcg64_next64,
    reference_next_goal,
    seed_generators,
    unpack_generator,
)
from envs.state import StateError

RECORDED = json.loads((Path(__file__).parent / "data" / "pogema_lifelong_episodes.json").read_text())["cases"]
RESTART = EnvSettings(collision="soft", on_target="restart", max_episode_steps=40, obs_radius=2)


def _crc(*arrays) -> int:
    return zlib.crc32(b"".join(np.asarray(a, dtype=np.int64).tobytes() for a in arrays))


def _case_id(case: dict) -> str:
    c = case["config"]
    where = "targets" if "targets_xy" in c else ("map" if "map" in c else "generated")
    return f"{where}-{c['num_agents']}-{c['collision_system']}-{c['max_episode_steps']}"


@pytest.mark.parametrize("case", RECORDED, ids=[_case_id(c) for c in RECORDED])
def test_restart_rule_equals_pogema_step_for_step(case):
    """Positions, goals, arrivals, observations and avg_throughput equal POGEMA 1.4.0's recorded episode at
    every step: generated maps, restricted cells, goal sequences and the benchmark's maps."""
    env = MAPFEnv.from_pogema(**case["config"])
    obs, info = env.reset(seed=0)
    keys = ("xy", "target_xy", "global_xy", "global_target_xy")
    mapf = case["config"].get("observation_type") == "MAPF"
    assert _crc(info["positions"], info["goals"]) == case["start"]
    assert not mapf or _crc(*[obs[k] for k in keys]) == case["obs0"]
    for t, digits in enumerate(case["actions"]):
        obs, reward, terminated, truncated, info = env.step(np.array([int(d) for d in digits]))
        assert _crc(info["positions"], info["goals"]) == case["state"][t], f"step {t + 1}"
        assert info["arrivals"] == case["arrivals"][t], f"step {t + 1}"
        assert reward == pytest.approx(info["arrivals"] / env.num_agents)
        assert not mapf or _crc(*[obs[k] for k in keys]) == case["obs"][t], f"step {t + 1}"
        assert not terminated
    assert truncated and info["metrics"]["avg_throughput"] == case["avg_throughput"]
    assert info["metrics"]["arrivals"] == sum(case["arrivals"])


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**63 - 1), st.integers(1, 2**32 - 1))
def test_compiled_pcg64_draws_equal_numpy(seed, k):
    """The packed PCG64 step and the bounded draw are numpy's: `Generator.integers` / `choice(k, 1)`."""
    rng = np.random.default_rng(seed)
    words = pack_generator(rng)
    assert int(pcg64_next64(words)) == int(rng.integers(0, 2**64, dtype=np.uint64))
    ours = [bounded_below(words, k) for _ in range(4)]
    assert ours == [int(rng.choice(k, 1)[0]) for _ in range(4)]
    assert unpack_generator(words).bit_generator.state == rng.bit_generator.state


def _random_map(data: st.DataObject) -> np.ndarray:
    rows, cols = data.draw(st.integers(1, 7)), data.draw(st.integers(1, 7))
    cells = data.draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols))
    free = np.array(cells, dtype=bool).reshape(rows, cols)
    free.flat[0] = True
    return free


@settings(max_examples=80, deadline=None)
@given(st.data())
def test_compiled_next_goals_equal_the_numpy_reference(data):
    """`draw_next_goals` draws what POGEMA's own calls (`Generator.choice` over the component or the listed
    cells, redrawn while equal to the cell to avoid) draw, for agents on and off their goals."""
    free = _random_map(data)
    listed = data.draw(st.booleans())
    open_cells = np.argwhere(free)
    radius = data.draw(st.integers(0, 3))
    possible = open_cells[data.draw(st.permutations(range(len(open_cells))))] if listed else None
    if listed and len(open_cells) == 1 and radius == 0:
        possible = None  # one cell to draw from and it is the one to avoid: POGEMA loops forever too
    pool = GoalPool.for_map(free, possible, radius)
    assert pool.kind == (DRAW_LISTED if possible is not None else DRAW_COMPONENT)
    n = data.draw(st.integers(1, 4))
    positions = open_cells[data.draw(st.lists(st.integers(0, len(open_cells) - 1), min_size=n, max_size=n))]
    on_goal = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    goals = np.where(on_goal[:, None], positions, open_cells[0]).astype(np.int64)
    seed = data.draw(st.integers(0, 2**32))
    generators = seed_generators(seed, n)
    rngs = [unpack_generator(g) for g in generators]
    expected = [
        reference_next_goal(rngs[i], pool, i, tuple(positions[i]))[0]
        if on_goal[i] or (positions[i] == goals[i]).all()
        else tuple(goals[i])
        for i in range(n)
    ]
    count = draw_next_goals(
        pool.kind, pool.cells, pool.offsets, pool.group, pool.cols, pool.shift, positions, goals, generators
    )
    assert count == int(np.all(positions == np.where(on_goal[:, None], positions, open_cells[0]), axis=1).sum())
    assert [tuple(g) for g in goals.tolist()] == expected
    for i in range(n):
        assert unpack_generator(generators[i]).bit_generator.state == rngs[i].bit_generator.state


def _scenario(**lifelong) -> Scenario:
    grid = Grid.from_string("....\n.#..\n....\n#...")
    return Scenario(grid, [[0, 0], [2, 3]], [[2, 2], [0, 3]], **lifelong)


def test_a_snapshot_restores_the_goals_and_their_generators():
    """get_state / set_state carry the current goals, the goal generators and the counts: the continuation
    from a restored snapshot equals the first one, draw for draw."""
    env = MAPFEnv(_scenario(goal_seed=5), settings=RESTART)
    env.reset(seed=1)
    moves = np.random.default_rng(0).integers(0, 5, size=(40, 2))
    for actions in moves[:10]:
        env.step(actions)
    snapshot = env.get_state()

    def rest():
        return [env.step(a)[4]["goals"].tolist() for a in moves[10:]], env.get_state().reached.tolist()

    first = rest()
    env.set_state(snapshot)
    assert rest() == first
    assert sum(first[1]) > 0


def test_goal_seed_none_draws_from_the_reset_seed():
    """Without a goal_seed the generators come from the reset seed: same seed, same goals; another, others."""

    def goals(seed: int) -> list:
        env = MAPFEnv(_scenario(), settings=RESTART)
        env.reset(seed=seed)
        return [env.step(a)[4]["goals"].tolist() for a in np.random.default_rng(0).integers(0, 5, size=(40, 2))]

    assert goals(3) == goals(3)
    assert goals(3) != goals(4)


def test_goal_sequences_start_over_after_the_last_goal():
    """An agent that finished its list gets its first goal again (POGEMA cycles, with a warning)."""
    grid = Grid.from_string("...")
    env = MAPFEnv(Scenario(grid, [[0, 0]], [[0, 1]], goal_sequences=[[[0, 1], [0, 2]]]), settings=RESTART)
    env.reset(seed=0)
    seen = [env.step(np.array([a]))[4]["goals"][0].tolist() for a in (4, 4, 3, 3)]
    assert seen == [[0, 2], [0, 1], [0, 2], [0, 2]]  # reached (0, 1), (0, 2), (0, 1) again, then stepped off


def test_a_one_cell_component_keeps_its_goal_instead_of_looping():
    """POGEMA would redraw forever for an agent alone in a one-cell component; here it keeps its goal."""
    grid = Grid.from_string(".#.\n##.")
    env = MAPFEnv(Scenario(grid, [[0, 0]], [[0, 0]], goal_seed=0), settings=RESTART)
    env.reset(seed=0)
    info = env.step(np.array([0]))[4]
    assert info["arrivals"] == 1 and info["goals"].tolist() == [[0, 0]]


def test_lifelong_states_from_outside_are_checked():
    """set_state refuses a lifelong state without goals or generators, with goals off the map, or with the
    lifelong fields on a classic env; one line each."""
    env = MAPFEnv(_scenario(goal_seed=0), settings=RESTART)
    env.reset(seed=0)
    good = env.get_state()
    for field, value in (
        ("goals", None),
        ("goals", np.array([[1, 1], [0, 0]])),
        ("generators", good.generators.astype(np.int64)),
        ("reached", np.array([-1, 0])),
        ("active", np.array([True, False])),
    ):
        bad = good.copy()
        setattr(bad, field, value)
        with pytest.raises(StateError) as error:
            env.set_state(bad)
        assert "\n" not in str(error.value)
    classic = MAPFEnv(_scenario(), settings=EnvSettings(collision="soft", on_target="nothing"))
    classic.reset(seed=0)
    bad = classic.get_state()
    bad.goals = good.goals
    with pytest.raises(StateError, match="lifelong"):
        classic.set_state(bad)


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"map": "a.A\n...", "on_target": "restart"}, "lettered map"),
        ({"size": 8, "num_agents": 2, "seed": None, "on_target": "restart"}, "seed"),
        (
            {"map": "...\n...", "agents_xy": [[0, 0]], "targets_xy": [[1, 1]], "on_target": "restart"},
            "goal sequences",
        ),
    ],
)
def test_from_pogema_refuses_what_pogema_cannot_play_in_lifelong_mode(fields, message):
    with pytest.raises(ScenarioError, match=message):
        MAPFEnv.from_pogema(**fields)


def test_scenario_goal_sequences_are_validated_and_kept():
    s = _scenario(goal_sequences=[[[2, 2], [3, 3]], [[0, 3]]])
    assert Scenario.from_dict(s.to_dict()) == s and s.first(1).goal_sequences[0].tolist() == [[2, 2], [3, 3]]
    for sequences, message in (
        ([[[2, 2]]], "one sequence of cells per agent"),
        ([[[0, 0]], [[0, 3]]], "must start with its goal"),
        ([[[2, 2], [1, 1]], [[0, 3]]], "off the map, blocked or unreachable"),
    ):
        with pytest.raises(ScenarioError, match=message):
            _scenario(goal_sequences=sequences)


def test_upcoming_goals_are_the_goals_the_agents_then_get():
    """`env.upcoming_goals(k)` lists the goals each agent will get, in order, without changing the episode."""
    env = MAPFEnv(_scenario(goal_seed=2), settings=EnvSettings("soft", "restart", 400, 2))
    env.reset(seed=0)
    planned = env.upcoming_goals(5)
    assert planned.shape == (2, 5, 2)
    seen: list[list[list[int]]] = [[], []]
    last = env.get_state().goals.copy()
    rng = np.random.default_rng(1)
    for _ in range(400):
        goals = env.step(rng.integers(0, 5, size=2))[4]["goals"]
        for i in range(2):
            if (goals[i] != last[i]).any():
                seen[i].append(goals[i].tolist())
        last = goals.copy()
    for i in range(2):
        assert len(seen[i]) >= 5 and seen[i][:5] == planned[i].tolist()


def test_the_mapf_observation_carries_future_goals_when_asked():
    """`MAPFEnv(..., future_goals=k)`: the MAPF observation holds each agent's next k goals, inside the
    observation space (Gymnasium's checker passes); refused outside lifelong MAPF or the MAPF observation."""
    from gymnasium.utils.env_checker import check_env

    env = MAPFEnv(_scenario(goal_seed=1), settings=RESTART, observation_type="MAPF", future_goals=3)
    obs, _ = env.reset(seed=0)
    assert obs["future_goals"].shape == (2, 3, 2) and np.array_equal(obs["future_goals"], env.upcoming_goals(3))
    assert env.observation_space.contains(dict(obs))
    check_env(MAPFEnv(_scenario(goal_seed=1), settings=RESTART, observation_type="MAPF", future_goals=2))
    for settings_, kind in ((RESTART, "default"), (EnvSettings("soft", "nothing"), "MAPF")):
        with pytest.raises(ValueError, match="future_goals needs lifelong"):
            MAPFEnv(_scenario(), settings=settings_, observation_type=kind, future_goals=2)
