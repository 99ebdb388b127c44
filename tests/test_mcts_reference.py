"""The compiled search against its plain-Python twin (hybrid.mcts.reference): the same tree, node for node."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
import hybrid
from envs.random import new_rng
from hybrid.mcts.reference import ReferenceSearch
from hybrid.mcts.search import search

CONFIGS = {
    "joint_mcts": ("joint_mcts", {}),
    "mamcts": ("mamcts", {}),
    "subgoal_mamcts": ("subgoal_mamcts", {}),
    "subgoal_mamcts_plus": ("subgoal_mamcts_plus", {}),
    "mamcts-widened": (
        "mamcts",
        dict(
            widening_alpha=0.5,
            widening_k=1.5,
            expand_order="heuristic",
            normalize_values=True,
            r_subgoal=0.1,
            rollout_depth=6,
        ),
    ),
    "mamcts-astar": (
        "mamcts",
        dict(
            rollout_policy="astar_subgoal",
            fill_policy="astar_subgoal",
            epsilon=0.3,
            agent_order="conflicts",
            tree_agents=2,
            rollout_depth=8,
        ),
    ),
    "joint-astar-widened": (
        "joint_mcts",
        dict(widening_alpha=0.5, fill_policy="astar_subgoal", r_subgoal=0.1, rollout_depth=5, normalize_values=True),
    ),
    "joint-pibt": ("joint_mcts", dict(fill_policy="pibt", rollout_policy="pibt", rollout_depth=4, c_p=0.5)),
    "plus-distance-tail": ("subgoal_mamcts_plus", dict(rollout_tail="distance")),
    "joint-distance-tail": ("joint_mcts", dict(rollout_tail="distance", rollout_depth=3)),
}


def _compare(world, state, config, seed, ranking):
    rng = new_rng(seed)
    ref = ReferenceSearch(world, state, config, int(rng[0]), pibt_ranking=ranking).run(config.iterations)
    res = search(world, state, config, rng, pibt_ranking=ranking)
    arrays, tree = ref.arrays(), res.tree
    size = tree.size
    assert size == len(ref.nodes)
    for name in ("visits", "stops", "parent", "depth", "level"):
        assert np.array_equal(arrays[name], getattr(tree, name)[:size]), name
    # sums of the same terms in the same order; numba may fuse a multiply-add, hence the tolerance
    assert np.allclose(arrays["value_sum"], tree.value_sum[:size], rtol=1e-12, atol=1e-12)
    action, decided, counts = ref.decide()
    assert np.array_equal(action, res.action) and np.array_equal(decided, res.decided)
    assert np.array_equal(counts, res.visit_counts)
    assert ref.sim_steps == res.sim_steps
    assert int(rng[0]) == ref.rng[0]  # the same draws, in the same order


@pytest.mark.parametrize("collision", ["random_priority", "priority", "soft"])
@pytest.mark.parametrize("case", list(CONFIGS))
def test_compiled_search_is_the_reference(case, collision):
    name, overrides = CONFIGS[case]
    config = hybrid.PRESETS[name].replace(iterations=50, **overrides)
    for k, agents in ((0, 3), (1, 6)):
        sc = envs.load_suite("labmaze-15x15")[k].first(agents)
        env = envs.MAPFEnv(sc, collision=collision, max_episode_steps=12)
        env.reset(seed=k)
        ranking = np.random.default_rng(k).permutation(agents)
        _compare(env.world, env.get_state(), config, seed=k, ranking=ranking)


@pytest.mark.parametrize("case", ["mamcts", "subgoal_mamcts_plus", "joint-pibt"])
def test_compiled_search_is_the_reference_with_on_target_nothing(case):
    name, overrides = CONFIGS[case]
    config = hybrid.PRESETS[name].replace(iterations=50, **overrides)
    sc = envs.load_suite("cooperative-16x16")[2].first(5)
    env = envs.MAPFEnv(sc, on_target="nothing", max_episode_steps=10)
    env.reset(seed=2)
    for _ in range(3):  # a few steps in, so that some agents may stand on their goals
        env.step(hybrid.make_planner("subgoal_mamcts", iterations=30, settings=env.settings).act(env))
    _compare(env.world, env.get_state(), config, seed=5, ranking=None)


@pytest.mark.parametrize(
    ("case", "map_index", "agents", "seed"),
    [("joint-pibt", 71, 5, 0), ("joint-pibt", 5, 5, 352), ("joint-distance-tail", 63, 1, 31)],
)
def test_compiled_search_is_the_reference_on_ties(case, map_index, agents, seed):
    """Cases hypothesis found: children of exactly equal value (PIBT's rollouts, a lone agent), so UCT's
    tie-break (the newest child) hangs on the last bit of a rollout return, which the reference must round
    as `rollout_return` does: (gamma^j * R) / n per step, and the distance tail summed, then discounted,
    with numba's integer power."""
    name, overrides = CONFIGS[case]
    config = hybrid.PRESETS[name].replace(iterations=40, **overrides)
    sc = envs.load_suite("cooperative-16x16")[map_index].first(agents)
    env = envs.MAPFEnv(sc, max_episode_steps=20)
    env.reset(seed=seed)
    _compare(env.world, env.get_state(), config, seed=seed, ranking=np.random.default_rng(seed).permutation(agents))


@settings(max_examples=12, deadline=None)
@given(st.sampled_from(list(CONFIGS)), st.integers(0, 99), st.integers(1, 8), st.integers(0, 2**31))
def test_compiled_search_is_the_reference_on_random_cases(case, map_index, agents, seed):
    name, overrides = CONFIGS[case]
    config = hybrid.PRESETS[name].replace(iterations=40, **overrides)
    sc = envs.load_suite("cooperative-16x16")[map_index].first(agents)
    env = envs.MAPFEnv(sc, max_episode_steps=20)
    env.reset(seed=seed)
    _compare(env.world, env.get_state(), config, seed=seed, ranking=np.random.default_rng(seed).permutation(agents))
