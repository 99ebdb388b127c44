"""The tree-free policies: compiled kernels against their plain-Python twins, legality, seeding, known cases."""

from __future__ import annotations

import re
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
import policies
from envs.grid_tables import move_table, reference_distance_tables
from envs.mapf_observation import ObservationError
from envs.random import new_rng
from envs.rules import MOVES, on_target_code
from envs.validate import validate_episode
from policies.astar import (
    NO_PATH,
    astar_actions,
    astar_search,
    make_astar_scratch,
    reference_astar,
    reference_astar_actions,
    stuck_agents,
)
from policies.interface import RulesError
from policies.pibt import DISTANCE_ORDER, make_pibt_scratch, pibt_step, priority_order, reference_pibt_step
from policies.random_policy import random_actions, reference_random_actions
from tests.conftest import random_scenario

POLICIES = [policies.RandomPolicy, policies.AStarPolicy, policies.PIBTPolicy]
COLLISIONS = ["random_priority", "priority", "soft"]
PROPERTY = settings(max_examples=150, deadline=None)


def rules(collision="random_priority", on_target="finish", max_steps=64):
    """The env rules a policy is built for (`settings=`); `run_episode` plays an env of the same rules."""
    return envs.EnvSettings(collision=collision, on_target=on_target, max_episode_steps=max_steps)


def run_episode(scenario, policy, env_seed=0):
    """Play one episode in an env of the rules the policy was built for (`policy.settings`); returns the
    actions, positions and active flags after each step, and the metrics."""
    env = envs.MAPFEnv(scenario, **policy.settings.env_kwargs())
    env.reset(seed=env_seed)
    actions, positions, active = [], [], []
    while True:
        before_active = env.get_state().active
        a = policy.act(env)
        assert a.shape == (scenario.num_agents,) and a.dtype == np.int64
        assert np.all((0 <= a) & (a <= 4)), a
        assert np.all(a[~before_active] == 0), "inactive agents must wait"
        _, _, terminated, truncated, info = env.step(a)
        actions.append(a)
        positions.append(info["positions"])
        active.append(info["active"])
        if terminated or truncated:
            return actions, positions, active, info["metrics"]


# --- random situations for the kernels -------------------------------------------------------


@st.composite
def situations(draw, max_side=7, max_agents=6):
    """A random small grid with agents on distinct free cells, goals on distinct free cells, some inactive."""
    rows, cols = draw(st.integers(1, max_side)), draw(st.integers(1, max_side))
    free = np.array(draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols)), dtype=bool)
    free = free.reshape(rows, cols)
    free[draw(st.integers(0, rows - 1)), draw(st.integers(0, cols - 1))] = True
    cells = np.argwhere(free)
    n = draw(st.integers(1, min(max_agents, len(cells))))
    starts = cells[draw(st.permutations(range(len(cells))))[:n]]
    goals = cells[draw(st.permutations(range(len(cells))))[:n]]
    active = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=bool)
    seed = draw(st.integers(0, 2**32))
    return free, starts.astype(np.int64), goals.astype(np.int64), active, seed


def bfs_length(free, blocked, start, goal):
    """Shortest path length avoiding `blocked` (the start excepted), or NO_PATH: an independent oracle."""
    rows, cols = free.shape
    dist = {tuple(start): 0}
    todo = deque([tuple(start)])
    while todo:
        cell = todo.popleft()
        if cell == tuple(goal):
            return dist[cell]
        for dr, dc in MOVES[1:].tolist():
            nxt = (cell[0] + dr, cell[1] + dc)
            if 0 <= nxt[0] < rows and 0 <= nxt[1] < cols and free[nxt] and nxt not in blocked and nxt not in dist:
                dist[nxt] = dist[cell] + 1
                todo.append(nxt)
    return NO_PATH


# --- compiled kernels against their twins ----------------------------------------------------


@PROPERTY
@given(situations(), st.booleans())
def test_random_actions_agree_with_reference(situation, avoid):
    free, starts, _, active, seed = situation
    rng = new_rng(seed)
    py = [int(rng[0])]
    out = np.zeros(len(starts), dtype=np.int64)
    random_actions(free, starts, active, avoid, rng, out)
    assert out.tolist() == reference_random_actions(free, starts, active, avoid, py).tolist()
    assert int(rng[0]) == py[0]
    if avoid:
        for (r, c), a in zip(starts.tolist(), out.tolist()):  # inactive agents wait, on their free cell
            tr, tc = r + MOVES[a][0], c + MOVES[a][1]
            assert 0 <= tr < free.shape[0] and 0 <= tc < free.shape[1] and free[tr, tc]


@PROPERTY
@given(situations())
def test_astar_search_agrees_with_reference_and_is_shortest(situation):
    free, starts, goals, active, _ = situation
    dist = reference_distance_tables(free, goals[:1])[0]
    start, goal = starts[0], goals[0]
    others = {tuple(p) for p, on in zip(starts[1:].tolist(), active[1:]) if on}
    blocked = np.zeros_like(free)
    for r, c in others:
        blocked[r, c] = True
    scratch = make_astar_scratch(*free.shape)
    for use_blocked in (True, False):
        got = astar_search(free, blocked, use_blocked, dist, start[0], start[1], scratch)
        want = reference_astar(free, others if use_blocked else set(), dist, tuple(start))
        assert tuple(int(x) for x in got) == want
        assert want[1] == bfs_length(free, others if use_blocked else set(), start, goal)
        if want[1] > 0:  # the first action leads onto a shortest path
            r, c = start + MOVES[want[0]]
            assert bfs_length(free, others if use_blocked else set(), (r, c), goal) == want[1] - 1
    assert not scratch.blocked.any()


def test_astar_breaks_ties_like_the_reference_on_open_maps():
    """Open maps have many shortest paths: the first actions agree only if the tie-breaking is identical."""
    grid = envs.pogema_scenario(size=12, density=0.1, num_agents=1, seed=0).grid
    free = grid.free
    cells = np.argwhere(free)
    scratch = make_astar_scratch(*free.shape)
    blocked = np.zeros_like(free)
    rng = np.random.default_rng(0)
    for goal in cells[rng.choice(len(cells), 12, replace=False)]:
        dist = reference_distance_tables(free, goal[None])[0]
        for start in cells[rng.choice(len(cells), 20, replace=False)]:
            got = astar_search(free, blocked, False, dist, start[0], start[1], scratch)
            assert tuple(int(x) for x in got) == reference_astar(free, set(), dist, tuple(start))


@PROPERTY
@given(situations(), st.data())
def test_astar_actions_agree_with_reference(situation, data):
    free, starts, goals, active, seed = situation
    dist = reference_distance_tables(free, goals)
    stuck = np.array(data.draw(st.lists(st.booleans(), min_size=len(starts), max_size=len(starts))), dtype=bool)
    rng = new_rng(seed)
    py = [int(rng[0])]
    scratch = make_astar_scratch(*free.shape)
    out = np.zeros(len(starts), dtype=np.int64)
    astar_actions(free, dist, starts, active, stuck, rng, scratch, out)
    assert out.tolist() == reference_astar_actions(free, dist, starts, active, stuck, py).tolist()
    assert int(rng[0]) == py[0]
    assert not scratch.blocked.any(), "the scratch must be clean between calls"


def test_stuck_rule():
    active = np.array([True, True, True, True, False])
    now = np.array([5, 4, 6, 0, 9])
    two_ago = np.array([5, 5, 4, 0, 9])
    assert stuck_agents(active, now, two_ago).tolist() == [True, False, True, False, False]
    assert not stuck_agents(active, now, None).any()


@settings(max_examples=300, deadline=None)
@given(situations(max_side=7, max_agents=10), st.booleans(), st.booleans(), st.data())
def test_pibt_step_agrees_with_reference_and_is_conflict_free(situation, plan_around, learned, data):
    """The kernel moves and draws as its twin, and the agents it plans have no vertex or swap conflict. With
    `plan_around`, some agents' actions are given (the search tree's): they keep them, and the others are
    planned around the cells they aim at (one boxed in by them stays, as any agent with no free candidate).
    With `learned`, given keys (few values, so ties happen) order the candidates instead of the distance."""
    free, starts, goals, active, seed = situation
    n = len(starts)
    dist = reference_distance_tables(free, goals)
    fixed = np.zeros(n, dtype=bool)
    if plan_around:
        fixed = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=bool)
    out = np.array(data.draw(st.lists(st.integers(0, 4), min_size=n, max_size=n)), dtype=np.int64)
    given_actions = {int(i): int(out[i]) for i in np.flatnonzero(active & fixed)}
    priorities = np.array(data.draw(st.permutations(range(n))), dtype=np.float64)
    order = priority_order(priorities, active & ~fixed)
    rng = new_rng(seed)
    py = [int(rng[0])]
    keys = DISTANCE_ORDER
    if learned:
        keys = np.array(data.draw(st.lists(st.sampled_from([-1.0, 0.0, 0.5, 2.0]), min_size=5 * n, max_size=5 * n)))
        keys = keys.reshape(n, 5)
    expected = reference_pibt_step(free, dist, starts, active, order, py, given_actions, keys if learned else None)
    scratch = make_pibt_scratch(*free.shape, n)
    pibt_step(free, dist, *move_table(free), starts, active, order, fixed, rng, scratch, out, keys)
    assert out.tolist() == expected.tolist()
    assert int(rng[0]) == py[0]
    assert np.all(scratch.occupied_now == -1) and np.all(scratch.occupied_next == -1)
    assert np.all(out[~active] == 0)
    nxt = starts + MOVES[out]
    planned = np.flatnonzero(active & ~fixed)  # every active agent when none is fixed
    assert len({tuple(nxt[i]) for i in planned}) == len(planned), "vertex conflict"
    for i in planned:
        assert free[tuple(nxt[i])]
        for j in planned:
            if i != j and tuple(nxt[i]) == tuple(starts[j]) and tuple(nxt[j]) == tuple(starts[i]):
                raise AssertionError(f"agents {i} and {j} swap")


def test_pibt_top_agent_takes_its_best_cell():
    free = np.ones((3, 3), dtype=bool)
    starts = np.array([[1, 1], [1, 2]], dtype=np.int64)
    goals = np.array([[1, 2], [1, 0]], dtype=np.int64)  # agent 0 wants agent 1's cell, agent 1 wants 0's
    dist = reference_distance_tables(free, goals)
    for seed in range(10):
        nxt = starts + MOVES[reference_pibt_step(free, dist, starts, np.ones(2, dtype=bool), np.array([0, 1]), [seed])]
        assert nxt[0].tolist() == [1, 2], "priority inheritance pushes agent 1 aside"
        assert nxt[1].tolist() in ([0, 2], [2, 2])


# --- the policies on envs ----------------------------------------------------------------------


@pytest.mark.parametrize("policy_class", POLICIES)
def test_policies_return_legal_actions_and_pass_the_validator(policy_class):
    rng = np.random.default_rng(5)
    for k in range(6):
        sc = random_scenario(rng, int(rng.integers(3, 9)), int(rng.integers(3, 9)), 0.25, int(rng.integers(1, 7)))
        for collision in COLLISIONS:
            for on_target in ("finish", "nothing"):
                policy = policy_class(seed=k, settings=rules(collision, on_target, max_steps=24))
                _, positions, active, _ = run_episode(sc, policy, env_seed=k)
                validate_episode(sc.grid.free, sc.goals, sc.starts, positions, active, on_target_code(on_target))


@pytest.mark.parametrize("policy_class", POLICIES)
@pytest.mark.parametrize("collision", COLLISIONS)
def test_validator_passes_on_16_agent_episodes(policy_class, collision):
    sc = envs.pogema_scenario(size=16, density=0.3, num_agents=16, seed=1)
    _, positions, active, _ = run_episode(sc, policy_class(seed=0, settings=rules(collision)))
    validate_episode(sc.grid.free, sc.goals, sc.starts, positions, active)


@pytest.mark.parametrize("policy_class", POLICIES)
def test_same_seed_same_episode(policy_class):
    sc = envs.pogema_scenario(size=12, density=0.3, num_agents=8, seed=3)
    first = run_episode(sc, policy_class(seed=7), env_seed=2)
    second = run_episode(sc, policy_class(seed=7), env_seed=2)
    assert all(np.array_equal(a, b) for a, b in zip(first[0], second[0])) and len(first[0]) == len(second[0])
    assert all(np.array_equal(a, b) for a, b in zip(first[1], second[1]))


def test_different_seeds_differ():
    sc = envs.pogema_scenario(size=12, density=0.3, num_agents=8, seed=3)
    a = run_episode(sc, policies.RandomPolicy(seed=1, settings=rules(max_steps=8)))[0]
    b = run_episode(sc, policies.RandomPolicy(seed=2, settings=rules(max_steps=8)))[0]
    assert any(not np.array_equal(x, y) for x, y in zip(a, b))


@pytest.mark.parametrize("policy_class", POLICIES)
def test_new_episode_is_detected(policy_class):
    """A reused policy plays a second episode (same or another scenario) exactly like a fresh one."""
    sc = envs.pogema_scenario(size=12, density=0.3, num_agents=8, seed=3)
    other = envs.pogema_scenario(size=10, density=0.2, num_agents=5, seed=4)
    policy = policy_class(seed=3)
    env = envs.MAPFEnv(sc)
    env.reset(seed=0)
    for _ in range(10):  # an episode left unfinished
        *_, terminated, truncated, _ = env.step(policy.act(env))
        assert not (terminated or truncated)
    again = run_episode(sc, policy, env_seed=1)[0]
    assert all(np.array_equal(x, y) for x, y in zip(again, run_episode(sc, policy_class(seed=3), env_seed=1)[0]))
    # a switch of scenario in the middle of an episode (not at step 0) also starts afresh
    env = envs.MAPFEnv(other)
    env.reset(seed=0)
    env.step(np.zeros(other.num_agents, dtype=np.int64))
    assert np.array_equal(policy.act(env), policy_class(seed=3).act(env))
    policy.reset()
    assert np.array_equal(policy.act(env), policy_class(seed=3).act(env))


def test_policies_read_only_world_and_state():
    class Facade:  # what a planner might hand over: a world and a state, nothing else
        def __init__(self, env):
            self.world, self._state = env.world, env.get_state()

        def get_state(self):
            return self._state.copy()

    sc = envs.pogema_scenario(size=12, density=0.3, num_agents=8, seed=3)
    env = envs.MAPFEnv(sc)
    env.reset(seed=0)
    for policy_class in POLICIES:
        assert np.array_equal(policy_class(seed=0).act(Facade(env)), policy_class(seed=0).act(env))
        assert isinstance(policy_class(seed=0), policies.Policy)


def test_exports_and_the_docs_example():
    assert {
        "AStarPolicy",
        "PIBTPolicy",
        "Policy",
        "PolicyError",
        "RandomPolicy",
        "UNREACHABLE",
        "distance_tables",
        "goal_distances",
    } <= set(policies.__all__)
    doc = (Path(__file__).parents[1] / "docs" / "policies.md").read_text()
    namespace: dict = {}
    exec(re.findall(r"```python\n(.*?)```", doc, re.S)[0], namespace)  # the protocol example
    assert namespace["actions"].shape == (16,) and namespace["actions"].dtype == np.int64


def test_bad_input_is_rejected():
    for bad in (-1, 1.5, "0", True):
        with pytest.raises(policies.PolicyError, match="seed"):
            policies.AStarPolicy(seed=bad)
    with pytest.raises(ObservationError, match=r"expected a MAPF observation .* or an env, got object"):
        policies.PIBTPolicy().act(object())
    sc = envs.pogema_scenario(size=8, density=0.2, num_agents=3, seed=0)
    parallel = envs.MAPFParallelEnv(sc)
    parallel.reset(seed=0)
    with pytest.raises(policies.PolicyError, match=r"world.*act_parallel.*got MAPFParallelEnv"):
        policies.PIBTPolicy().act(parallel)
    env = envs.MAPFEnv(sc)
    view, _ = env.reset(seed=0)  # the "default" observation: local views only
    with pytest.raises(ObservationError, match=r"^got an array of shape \(3, 3, 11, 11\)"):
        policies.PIBTPolicy().act(view)


@pytest.mark.parametrize("policy_class", POLICIES)
def test_an_env_of_other_rules_is_refused(policy_class):
    """An agent plans for the rules it was built for: an env that plays others is refused, naming both."""
    sc = envs.pogema_scenario(size=8, density=0.2, num_agents=3, seed=0)
    env = envs.MAPFEnv(sc)  # random_priority
    env.reset(seed=0)
    policy = policy_class(settings=envs.EnvSettings(collision="soft"))
    both = r"plans for EnvSettings\(collision='soft'.* but the env plays EnvSettings\(collision='random_priority'"
    with pytest.raises(RulesError, match=both + r".*build it with settings=env.settings"):
        policy.act(env)
    assert policy_class(settings=env.settings).act(env).shape == (3,)


# --- hand-made cases with a known answer ------------------------------------------------------

MAZE = """\
.#.....#..
.#.###.#.#
...#...#..
####.####.
.....#....
.###.#.##.
...#...#..
"""


@pytest.mark.parametrize("collision", COLLISIONS)
def test_astar_alone_walks_a_maze_along_a_shortest_path(collision):
    grid = envs.Grid.from_string(MAZE)
    start, goal = (0, 0), (6, 9)
    length = int(reference_distance_tables(grid.free, np.array([goal]))[0][start])
    assert length > 20
    sc = envs.Scenario(grid, [start], [goal])
    _, positions, _, metrics = run_episode(sc, policies.AStarPolicy(seed=0, settings=rules(collision)))
    assert metrics["CSR"] == 1.0 and metrics["makespan"] == length and len(positions) == length


def test_astar_takes_random_actions_when_stuck():
    """Head-on in a one-cell-wide corridor plain A* would push forever; the paper's rule makes agents back off."""
    sc = envs.Scenario(envs.Grid.from_string("......."), [(0, 1), (0, 5)], [(0, 6), (0, 0)])
    dist = reference_distance_tables(sc.grid.free, sc.goals)
    _, positions, _, _ = run_episode(sc, policies.AStarPolicy(seed=0, settings=rules("priority", max_steps=30)))
    previous = sc.starts
    backed_off = False
    for pos in positions:
        for i in range(2):
            backed_off |= dist[i][tuple(pos[i])] > dist[i][tuple(previous[i])]
        previous = pos
    assert backed_off


SIDING = ".#####.\n......."  # a corridor with a one-cell pocket above each end


@pytest.mark.parametrize("collision", ["priority", "soft"])
def test_pibt_swaps_two_agents_through_a_siding(collision):
    sc = envs.Scenario(envs.Grid.from_string(SIDING), [(1, 0), (1, 6)], [(1, 6), (1, 0)])
    for seed in range(8):
        *_, metrics = run_episode(sc, policies.PIBTPolicy(seed=seed, settings=rules(collision)), env_seed=seed)
        assert metrics["CSR"] == 1.0 and metrics["makespan"] <= 24, (seed, metrics)


def test_pibt_moves_execute_exactly_under_soft_collisions():
    """PIBT proposes no vertex or swap conflict, so the classic-MAPF rule carries out every proposed move."""
    for on_target in ("finish", "nothing"):
        sc = envs.pogema_scenario(size=16, density=0.3, num_agents=16, seed=2)
        env = envs.MAPFEnv(sc, collision="soft", on_target=on_target)
        env.reset(seed=0)
        policy = policies.PIBTPolicy(seed=0, settings=env.settings)
        for _ in range(40):
            before = env.get_state()
            a = policy.act(env)
            _, _, terminated, truncated, info = env.step(a)
            moved = before.positions + MOVES[a]
            assert np.array_equal(info["positions"][before.active], moved[before.active])
            if terminated or truncated:
                break


def _csr(scenarios, policy_class):
    return float(np.mean([run_episode(sc, policy_class(seed=0))[3]["CSR"] for sc in scenarios]))


def test_pibt_solves_random_maps_at_least_as_often_as_astar():
    scenarios = [envs.pogema_scenario(size=16, density=0.2, num_agents=8, seed=s) for s in range(10)]
    pibt, astar = _csr(scenarios, policies.PIBTPolicy), _csr(scenarios, policies.AStarPolicy)
    assert pibt >= 0.9 and pibt >= astar


def test_pibt_beats_astar_on_cooperative_maps():
    suite = envs.load_suite("cooperative-16x16")
    scenarios = [suite[i].first(8) for i in range(10)]
    pibt, astar = _csr(scenarios, policies.PIBTPolicy), _csr(scenarios, policies.AStarPolicy)
    assert pibt >= 0.9 and pibt >= astar + 0.5, (pibt, astar)
