"""The anchored search for classic MAPF (hybrid.mcts.anchored) and its exact plan repair (policies.plan_repair):
repairs against the breadth-first oracle, episodes never worse than the anchor's plan, repairs that do cut the
cost of a plain LaCAM plan, the plan played unchanged under the sequential rules, and bad calls refused."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
import hybrid
from envs.rules import MOVES
from hybrid.mcts.anchored import AnchoredPlanner
from policies import PolicyError, goal_distances, lacam_search
from policies.lacam import LaCAMLNSPolicy, LaCAMPolicy
from policies.lns import NOBODY, agent_cost, neighbour_table
from policies.lns_reference import reference_earliest_arrival
from policies.plan_repair import repair_plan
from tests.conftest import random_scenario
from tests.test_lacam import play

CLASSIC = envs.EnvSettings(collision="soft", on_target="nothing", max_episode_steps=64)


def _tables(sc):
    cols = sc.grid.free.shape[1]
    goals = (sc.goals[:, 0] * cols + sc.goals[:, 1]).astype(np.int64)
    dist = goal_distances(sc.grid.free, sc.goals).reshape(len(goals), -1).astype(np.int64)
    return goals, np.ascontiguousarray(dist), neighbour_table(sc.grid.free)


@settings(max_examples=120, deadline=None)
@given(st.integers(0, 10**6), st.integers(0, 4), st.data())
def test_a_repair_takes_the_move_and_the_earliest_path_after_it(seed, action, data):
    rng = np.random.default_rng(seed)
    sc = random_scenario(rng, 6, 6, 0.2, int(rng.integers(2, 6)))
    result = lacam_search(sc.grid.free, sc.goals, sc.starts, rotations=True, rng=0, node_limit=5000)
    if not result.solved:
        return
    goals, dist, nbr = _tables(sc)
    k = data.draw(st.integers(0, len(result.cells) - 1))
    plan = result.cells[k:]
    i = data.draw(st.integers(0, plan.shape[1] - 1))
    cols = sc.grid.free.shape[1]
    r, c = divmod(int(plan[0, i]), cols) + MOVES[action]
    if not (0 <= r < sc.grid.free.shape[0] and 0 <= c < cols and sc.grid.free[r, c]):
        return
    cell = r * cols + c
    horizon = 12
    repair = repair_plan(plan, goals, dist, nbr, np.array([i]), np.array([cell]), horizon)
    work = np.concatenate([plan, np.repeat(plan[-1:], max(horizon + 1 - len(plan), 0), axis=0)])
    nxt = work[1].copy()
    nxt[i] = cell
    others = [j for j in range(plan.shape[1]) if j != i]
    swap = any(work[0, j] == cell and nxt[j] == work[0, i] for j in others)
    if len(set(nxt.tolist())) < len(nxt) or swap:
        assert repair is None  # the move itself conflicts with the plan
        return
    occ = np.full((len(work) - 1, nbr.shape[0]), NOBODY, dtype=np.int32)
    for j in others:
        occ[np.arange(len(work) - 1), work[1:, j]] = j
    arrival = reference_earliest_arrival(occ, nbr, cell, int(goals[i]), False, False)
    if arrival is None:
        assert repair is None
        return
    assert repair is not None
    cells = repair.cells
    assert np.array_equal(cells[0], plan[0]) and cells[1, i] == cell
    assert np.array_equal(np.delete(cells, i, axis=1), np.delete(work[: len(cells)], i, axis=1))
    for t in range(1, len(cells)):  # conflict-free: no shared cell, no swap, moves to neighbours or waits
        assert len(set(cells[t].tolist())) == len(cells[t])
        step = np.abs(cells[t] // cols - cells[t - 1] // cols) + np.abs(cells[t] % cols - cells[t - 1] % cols)
        assert step.max() <= 1
        for j in others:
            assert not (cells[t, i] == cells[t - 1, j] and cells[t, j] == cells[t - 1, i])
    expected = 0 if arrival == 0 and plan[0, i] == goals[i] else 1 + arrival
    assert repair.cost_after == agent_cost(cells, goals, i, False) == expected
    assert repair.cost_before == agent_cost(work, goals, i, False)


def _episode(agent, sc, rules=CLASSIC):
    metrics = play(sc, agent)  # validated
    return metrics, dict(getattr(agent, "last_anchor_info", {}))


@pytest.mark.slow
def test_the_anchored_search_is_never_worse_than_its_plan_and_improves_a_plain_lacam_plan():
    improved = 0
    for seed in range(6):
        sc = envs.pogema_scenario(size=12, density=0.2, num_agents=16, seed=seed)
        for anchor, alone in (("lacam", LaCAMPolicy), ("lacam_lns", LaCAMLNSPolicy)):
            searched, info = _episode(
                hybrid.make_agent(f"classic_mamcts:iterations=60,anchor={anchor}", seed=1, settings=CLASSIC), sc
            )
            base, _ = _episode(alone(seed=1, settings=CLASSIC), sc)
            assert searched["CSR"] >= base["CSR"] and searched["SoC"] <= base["SoC"]
            assert info["kept"] <= info["tried"] and (info["saved"] > 0) == (info["kept"] > 0)
            assert searched["SoC"] == base["SoC"] - info["saved"]  # the plan is played exactly: savings are real
            improved += anchor == "lacam" and searched["SoC"] < base["SoC"]
    assert improved >= 2


def test_anchored_episodes_are_reproducible_and_the_plan_is_kept_under_the_sequential_rules():
    sc = envs.pogema_scenario(size=10, density=0.2, num_agents=8, seed=4)
    runs = [_episode(hybrid.make_agent("classic_mamcts:iterations=40", seed=2, settings=CLASSIC), sc) for _ in range(2)]
    assert runs[0] == runs[1]
    sequential = envs.EnvSettings(collision="priority", on_target="nothing", max_episode_steps=64)
    agent = hybrid.make_agent("classic_mamcts:iterations=40", seed=2, settings=sequential)
    assert isinstance(agent, AnchoredPlanner)
    searched, info = _episode(agent, sc)
    alone, _ = _episode(LaCAMLNSPolicy(seed=2, settings=sequential), sc)
    assert searched == alone and info["searches"] == 0


def test_adopting_a_plan_needs_a_plan_that_starts_now():
    sc = envs.pogema_scenario(size=10, density=0.2, num_agents=6, seed=1)
    agent = LaCAMPolicy(seed=0, settings=CLASSIC)
    with pytest.raises(PolicyError, match="call act first"):
        agent.adopt_plan(np.zeros((2, 6), dtype=np.int64))
    env = envs.MAPFEnv(sc, **CLASSIC.env_kwargs())
    env.reset(seed=0)
    agent.act(env)
    plan = agent.plan_ahead()
    assert plan is not None and plan.shape[1] == 6
    with pytest.raises(PolicyError, match="start at the configuration now"):
        agent.adopt_plan(plan[1:])
    assert np.array_equal(agent.adopt_plan(plan), agent.adopt_plan(plan))


def test_an_unknown_anchor_is_refused():
    with pytest.raises(hybrid.ConfigError, match="anchor must be one of"):
        hybrid.make_planner("classic_mamcts", anchor="pibt")


def test_the_learned_guided_preset_plays_valid_episodes_never_worse_than_its_learned_anchor():
    sc = envs.pogema_scenario(size=12, density=0.2, num_agents=12, seed=5)
    agent = hybrid.make_agent("classic_guided_mamcts:iterations=40", seed=1, settings=CLASSIC)
    assert isinstance(agent, AnchoredPlanner) and agent.config.anchor_order == "learned"
    assert agent.config.rollout_policy == "linear_pibt" and agent.config.linear_weights() is not None
    searched, info = _episode(agent, sc)  # validated
    anchor, _ = _episode(LaCAMLNSPolicy(seed=1, settings=CLASSIC, order="learned"), sc)
    assert searched["CSR"] == 1.0 and searched["SoC"] == anchor["SoC"] - info["saved"] <= anchor["SoC"]
    with pytest.raises(hybrid.ConfigError, match="anchor_order"):
        hybrid.make_planner("classic_mamcts", anchor_order="no/such/checkpoint")
