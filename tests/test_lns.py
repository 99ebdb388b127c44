"""LNS refinement (policies.lns): the space-time A* against its breadth-first twin, refined plans against the
validator, costs never rising, determinism, no following under the sequential rules, and the refining agent."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import envs
import hybrid
from envs.rules import FINISH, NOTHING
from envs.validate import validate_episode
from hybrid.eval.agents import AlgorithmError
from policies import LaCAMPolicy, PolicyError, goal_distances, lacam_search, lns
from policies.lacam import REFINE_WORK
from policies.lns import GONE, NO_PATH, NOBODY, plan_cost, refine_plan, space_time_astar
from policies.lns_reference import reference_earliest_arrival
from tests.conftest import random_scenario
from tests.test_lacam import play


def _plan(seed: int, finish: bool, rotations: bool = True, side: int = 7, agents: int = 6):
    rng = np.random.default_rng(seed)
    sc = random_scenario(rng, side, side, 0.2, int(rng.integers(2, agents + 1)))
    result = lacam_search(sc.grid.free, sc.goals, sc.starts, finish=finish, rotations=rotations, rng=0, node_limit=5000)
    return sc, result


def _goal_cells(sc):
    return (sc.goals[:, 0] * sc.grid.free.shape[1] + sc.goals[:, 1]).astype(np.int64)


def _check(sc, cells, finish):
    cols = sc.grid.free.shape[1]
    shown = np.where(cells == GONE, _goal_cells(sc), cells)
    positions = np.stack([shown // cols, shown % cols], axis=-1)
    validate_episode(
        sc.grid.free, sc.goals, sc.starts, list(positions[1:]), list(cells[1:] != GONE), FINISH if finish else NOTHING
    )
    assert np.array_equal(positions[0], sc.starts)


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 10**6), st.booleans(), st.booleans(), st.integers(0, 20), st.data())
def test_the_space_time_search_finds_the_earliest_arrival(seed, finish, no_follow, slack, data):
    """Agent i replanned against the others' LaCAM paths: the same arrival as the twin's BFS, on a valid path."""
    sc, result = _plan(seed, finish)
    assume(result.solved)
    n = len(sc.goals)
    i = data.draw(st.integers(0, n - 1))
    cells = np.concatenate([result.cells, np.repeat(result.cells[-1:], slack, axis=0)])
    assume(cells[0, i] != GONE)
    goals = _goal_cells(sc)
    occ = np.full((len(cells), sc.grid.free.size), NOBODY, dtype=np.int32)
    for j in range(n):
        if j != i:
            lns._mark(occ, cells, goals, j, finish, j)
    nbr = lns.neighbour_table(sc.grid.free)
    dist = goal_distances(sc.grid.free, sc.goals).reshape(n, -1)
    scratch = lns.make_scratch(len(cells) - 1, sc.grid.free.size, n, 1)
    out = np.zeros(len(cells), dtype=np.int64)
    work = np.zeros(1, dtype=np.int64)
    got = space_time_astar(
        occ, nbr, dist[i], cells[0, i], goals[i], finish, no_follow, *scratch[:1], 1, *scratch[1:3], out, work
    )
    assert work[0] >= (0 if got == NO_PATH else got + 1)  # each step of the path it found was expanded
    want = reference_earliest_arrival(occ, nbr, int(cells[0, i]), int(goals[i]), finish, no_follow)
    assert (None if got == NO_PATH else got) == want
    if not no_follow:
        assert got != NO_PATH and got <= lns.agent_cost(cells, goals, i, finish)  # its own old path is allowed
    if got != NO_PATH:
        cells[:, i] = out
        assert lns.agent_cost(cells, goals, i, finish) == got
        _check(sc, cells, finish)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10**6), st.booleans(), st.booleans(), st.integers(1, 6))
def test_refined_plans_are_valid_and_never_cost_more(seed, finish, no_follow, size):
    sc, result = _plan(seed, finish, rotations=not no_follow, side=8, agents=10)
    assume(result.solved)
    goals = _goal_cells(sc)
    refined = refine_plan(
        sc.grid.free, sc.goals, result.cells, finish=finish, no_follow=no_follow, rng=seed, iterations=60, size=size
    )
    _check(sc, refined.cells, finish)
    assert refined.cost == plan_cost(refined.cells, goals, finish) <= refined.cost_before
    assert refined.cost_before == plan_cost(result.cells, goals, finish)
    assert refined.iterations == 60 and refined.accepted <= refined.iterations
    again = refine_plan(
        sc.grid.free, sc.goals, result.cells, finish=finish, no_follow=no_follow, rng=seed, iterations=60, size=size
    )
    assert np.array_equal(again.cells, refined.cells)
    if no_follow:  # nobody moves into a cell someone left in the same step, unless the plan had it already
        steps = max(len(result.cells), len(refined.cells))
        old, new = (
            np.concatenate([c, np.repeat(c[-1:], steps - len(c), axis=0)]) for c in (result.cells, refined.cells)
        )
        changed = [i for i in range(len(goals)) if not np.array_equal(old[:, i], new[:, i])]
        for t in range(len(new) - 1):
            for i in changed:
                here, there = new[t, i], new[t + 1, i]
                if there not in (GONE, here):  # neither follower nor leader of anyone
                    assert not any(new[t, j] == there or new[t + 1, j] == here for j in range(len(goals)) if j != i)


def test_refinement_cuts_the_cost_of_a_benchmark_plan_toward_the_lower_bound():
    sc = envs.pogema_scenario(size=20, density=0.3, num_agents=40, seed=3)
    result = lacam_search(sc.grid.free, sc.goals, sc.starts, rng=0)
    refined = refine_plan(sc.grid.free, sc.goals, result.cells, horizon=128, rng=0, iterations=1500)
    bound = int(np.maximum(envs.generators.shortest_path_lengths(sc), 1).sum())
    assert bound <= refined.cost < 0.95 * refined.cost_before and refined.accepted > 0
    _check(sc, refined.cells, False)


def test_a_work_limit_stops_the_refinement_at_the_same_plan_on_any_machine():
    sc = envs.pogema_scenario(size=20, density=0.3, num_agents=40, seed=3)
    result = lacam_search(sc.grid.free, sc.goals, sc.starts, rng=0)
    args = (sc.grid.free, sc.goals, result.cells)
    free_run = refine_plan(*args, horizon=128, rng=0, iterations=400)
    limit = free_run.expansions // 3
    limited = [refine_plan(*args, horizon=128, rng=0, iterations=400, work_limit=limit) for _ in range(2)]
    assert limited[0].expansions >= limit > 0 and limited[0].iterations < free_run.iterations
    assert np.array_equal(limited[0].cells, limited[1].cells) and limited[0].iterations == limited[1].iterations
    assert free_run.cost <= limited[0].cost <= limited[0].cost_before
    # the work limit stops between iterations: the limited run is the free run's beginning
    prefix = refine_plan(*args, horizon=128, rng=0, iterations=limited[0].iterations)
    assert np.array_equal(prefix.cells, limited[0].cells) and prefix.expansions == limited[0].expansions
    loose = refine_plan(*args, horizon=128, rng=0, iterations=400, work_limit=free_run.expansions + 1)
    assert np.array_equal(loose.cells, free_run.cells)


def test_bad_plans_and_budgets_are_refused():
    sc, result = _plan(1, False)
    args = (sc.grid.free, sc.goals, result.cells)
    for bad in (
        {"iterations": -1},
        {"iterations": 1.5},
        {"time_budget": 0},
        {"size": 0},
        {"size": True},
        {"work_limit": 0},
        {"work_limit": 2.5},
    ):
        with pytest.raises(PolicyError):
            refine_plan(*args, **bad)
    with pytest.raises(PolicyError, match="only a solved plan"):
        refine_plan(sc.grid.free, sc.goals, result.cells[:1] if result.length else result.cells[:0])
    with pytest.raises(PolicyError, match="cells"):
        refine_plan(sc.grid.free, sc.goals, result.cells[:, :1])
    with pytest.raises(PolicyError):
        LaCAMPolicy(refine=-3)
    free = envs.Grid.from_string("...\n.#.").free
    goals = [[0, 2], [0, 0]]
    for plan, match in [
        ([[0, 2], [2, -1]], "not a neighbour"),  # rows are steps: agent 0 jumps from cell 0 to cell 2
        ([[0, 2], [3, 5], [4, -1]], "blocked cell"),
        ([[0, 2], [1, 1]], "two agents in one cell at step 1"),
        ([[0, 2], [-1, 1], [1, -1]], "brings back"),
        ([[0, 7], [1, 0]], "flat cells of the 2x3 map"),
        ([[0.0, 2.0], [1.0, 0.0]], "integer cells"),
    ]:
        with pytest.raises(PolicyError, match=match):
            refine_plan(free, goals, np.array(plan), finish=True)


@pytest.mark.parametrize(
    "collision, on_target", [("soft", "nothing"), ("random_priority", "finish"), ("priority", "nothing")]
)
def test_the_refining_agent_plays_its_shorter_plan(collision, on_target):
    rules = envs.EnvSettings(collision=collision, on_target=on_target, max_episode_steps=128)
    better = 0
    for seed in range(3):
        sc = envs.pogema_scenario(size=16, density=0.3, num_agents=24, seed=seed)
        plain = play(sc, LaCAMPolicy(seed=0, settings=rules))
        agent = LaCAMPolicy(seed=0, settings=rules, refine=400)
        metrics = play(sc, agent)
        info = agent.last_plan_info["refined"]
        assert metrics["CSR"] == 1.0 and agent.plans == 1 and info["cost"] <= info["cost_before"]
        if collision == "soft":
            assert metrics["SoC"] == info["cost"] and metrics["makespan"] == agent.last_plan_info["length"]
        better += metrics["SoC"] < plain["SoC"]
    assert better >= 2


def test_the_registry_has_lacam_lns():
    agent = hybrid.make_agent("lacam_lns", seed=1, settings=envs.EnvSettings(collision="soft", on_target="nothing"))
    assert isinstance(agent, LaCAMPolicy) and agent.refine > 0
    # every default budget is work, not seconds: the same plan on any machine and under any load
    assert agent.time_budget is None and agent.refine_time is None and agent.refine_work == REFINE_WORK
    lighter = hybrid.make_agent("lacam_lns:refine_work=1000", seed=1)
    assert lighter.refine_work == 1000 and lighter.refine == agent.refine
    with pytest.raises(AlgorithmError, match="work limit"):
        hybrid.make_agent("lacam_lns:refine_work=0")
