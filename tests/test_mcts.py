"""The planners of `hybrid`: the public API, legal and reproducible decisions, tree invariants, solutions that
pass the validator, the corridor a planner must solve cooperatively, the joint tree's memory bound, and the
Python-evaluator path."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

import envs
import hybrid
from envs.grid_tables import goal_distances
from envs.random import new_rng
from envs.rules import MOVES
from envs.validate import validate_episode
from hybrid.errors import ConfigError, EvaluatorError, SearchInputError
from hybrid.mcts.config import FIELD_NAMES
from hybrid.mcts.parts import LeafBatch, RolloutValue, masked_prior
from hybrid.mcts.search import FIRST_CHUNK, GROW_FROM, search
from hybrid.mcts.tree import check_invariants

PRESET_NAMES = ["joint_mcts", "mamcts", "subgoal_mamcts", "subgoal_mamcts_plus"]


def _scenario(agents: int = 8, index: int = 3, suite: str = "cooperative-16x16") -> envs.Scenario:
    return envs.load_suite(suite)[index].first(agents)


def _play(planner, env, steps: int | None = None, check=None):
    """Run an episode (or `steps` steps) with `planner`; returns positions, active, and the last info."""
    positions, active, info = [], [], {}
    t = 0
    while steps is None or t < steps:
        actions = planner.act(env)
        if check is not None:
            check(env, actions)
        _, _, terminated, truncated, info = env.step(actions)
        positions.append(info["positions"])
        active.append(info["active"])
        t += 1
        if terminated or truncated:
            break
    return positions, active, info


def _legal(env, actions):
    """Valid codes; the agents the tree decided never aim at an obstacle or off the grid."""
    assert actions.shape == (env.num_agents,) and actions.dtype == np.int64
    assert np.all((actions >= 0) & (actions < 5))
    state, free = env.get_state(), env.world.free
    for i in np.flatnonzero(state.active):
        r, c = state.positions[i] + MOVES[actions[i]]
        assert 0 <= r < free.shape[0] and 0 <= c < free.shape[1] and free[r, c], f"agent {i} aims at ({r}, {c})"


# --- the public API ------------------------------------------------------------------------------------


def test_presets_hold_the_papers_settings():
    assert set(PRESET_NAMES) <= set(hybrid.PRESETS)
    for name in PRESET_NAMES:
        cfg = hybrid.PRESETS[name]
        assert (cfg.iterations, cfg.c_p, cfg.gamma, cfg.r_target) == (1000, 1.0, 0.9, 1.0)
    assert hybrid.PRESETS["joint_mcts"].tree == "joint" and hybrid.PRESETS["mamcts"].tree == "agents"
    for name in ("joint_mcts", "mamcts"):
        cfg = hybrid.PRESETS[name]
        assert (cfg.r_subgoal, cfg.rollout_depth, cfg.rollout_policy, cfg.fill_policy) == (
            0.0,
            None,
            "random",
            "random",
        )
    paper = hybrid.PRESETS["subgoal_mamcts"]
    assert (paper.r_subgoal, paper.rollout_depth, paper.rollout_policy, paper.fill_policy) == (
        0.1,
        10,
        "random",
        "random",
    )
    assert not (paper.normalize_values or paper.reuse_tree) and paper.agent_order == "index"
    assert paper.tree_agents is None and paper.widening_alpha == 0.0


def test_make_planner_validates_names_and_values():
    with pytest.raises(ConfigError, match="subgoal_mamcts"):
        hybrid.make_planner("subgoal_mcts")
    with pytest.raises(ConfigError, match="iterations"):
        hybrid.make_planner("mamcts", iteration=10)
    for bad in (
        dict(iterations=0),
        dict(c_p=-1.0),
        dict(gamma=1.5),
        dict(rollout_depth=0),
        dict(tree="graph"),
        dict(fill_policy="greedy"),
        dict(agent_order="random"),
        dict(time_budget=0.0),
        dict(seed=-1),
        dict(epsilon=2.0),
        dict(widening_alpha=-0.1),
        dict(reuse_tree="yes"),
        dict(value_fn=3),
        dict(tree_agents=0),
        dict(iterations=10.5),
    ):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            hybrid.make_planner("mamcts", **bad)
    planner = hybrid.make_planner(
        "subgoal_mamcts", iterations=7, seed=3, c_p=0.5, gamma=0.8, rollout_depth=4, time_budget=1.0, reuse_tree=True
    )
    assert (planner.config.iterations, planner.config.seed, planner.config.r_subgoal) == (7, 3, 0.1)
    assert "iterations" in FIELD_NAMES and isinstance(ConfigError("x"), ValueError)


def test_every_preset_takes_the_common_options():
    env = envs.MAPFEnv(_scenario(4))
    env.reset(seed=0)
    for name in PRESET_NAMES:
        planner = hybrid.make_planner(
            name, iterations=40, time_budget=600.0, seed=1, c_p=2.0, gamma=0.5, rollout_depth=3, reuse_tree=True
        )
        _legal(env, planner.act(env))
        result = planner.last_result
        assert result.iterations == 40 and result.wall_time > 0 and result.sim_steps > 0
        assert result.visit_counts.shape == (4, 5) and result.level_visits.shape == (len(result.agents), 5)


# --- decisions: legal, reproducible, trees that keep their invariants ----------------------------------------


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_planner_plays_legal_reproducible_valid_episodes(name):
    sc = _scenario(8)

    def run(seed):
        env = envs.MAPFEnv(sc, max_episode_steps=24)
        env.reset(seed=0)
        planner = hybrid.make_planner(name, iterations=150, seed=seed, settings=env.settings)
        trees = []

        def check(env, actions):
            _legal(env, actions)
            result = planner.last_result
            check_invariants(result.tree)
            assert result.tree.size <= result.tree.capacity
            assert np.all(result.decided <= env.get_state().active)
            trees.append(np.concatenate([result.tree.visits, result.tree.value_sum, result.tree.joint_action.ravel()]))

        positions, active, info = _play(planner, env, check=check)
        validate_episode(env.world.free, env.world.goals, sc.starts, positions, active)
        return positions, trees, info["metrics"]

    first, second, other = run(5), run(5), run(6)
    assert all(np.array_equal(a, b) for a, b in zip(first[0], second[0]))
    assert all(np.array_equal(a, b) for a, b in zip(first[1], second[1]))
    assert first[2] == second[2]
    assert not all(np.array_equal(a, b) for a, b in zip(first[1], other[1]))


def test_reset_restarts_the_generator():
    env = envs.MAPFEnv(_scenario(6))
    env.reset(seed=0)
    planner = hybrid.make_planner("subgoal_mamcts", iterations=100, seed=2)
    first = planner.act(env)
    planner.act(env)
    planner.reset()
    assert np.array_equal(planner.act(env), first)


@pytest.mark.parametrize(
    "collision,on_target", [("priority", "finish"), ("soft", "finish"), ("random_priority", "nothing")]
)
def test_planners_follow_the_envs_rules(collision, on_target):
    sc = _scenario(6, index=7)
    for name in PRESET_NAMES:
        env = envs.MAPFEnv(sc, collision=collision, on_target=on_target, max_episode_steps=12)
        env.reset(seed=1)
        planner = hybrid.make_planner(name, iterations=60, settings=env.settings)
        positions, active, _ = _play(planner, env, check=lambda e, a, p=planner: check_invariants(p.last_result.tree))
        validate_episode(env.world.free, env.world.goals, sc.starts, positions, active, on_target=env.world.on_target)


def test_planner_does_not_touch_the_env():
    env = envs.MAPFEnv(_scenario(8))
    env.reset(seed=3)
    before = env.get_state()
    hybrid.make_planner("subgoal_mamcts_plus", iterations=200).act(env)
    after = env.get_state()
    assert np.array_equal(before.positions, after.positions) and np.array_equal(before.active, after.active)
    assert before.step == after.step and np.array_equal(before.rng, after.rng)


def test_mamcts_chain_decides_a_prefix_of_the_levels_and_fills_the_rest():
    env = envs.MAPFEnv(_scenario(16, index=0))
    env.reset(seed=0)
    planner = hybrid.make_planner("subgoal_mamcts", iterations=300)
    planner.act(env)
    result = planner.last_result
    decided_levels = result.decided[result.agents]
    k = int(decided_levels.sum())
    assert 1 <= k < 16 and np.all(decided_levels[:k])  # the chain is a prefix of the level order
    level_visits = result.level_visits
    assert level_visits[0].sum() == 300 and np.all(level_visits[k:] == 0)
    for lvl in range(1, k):  # each level's visits are those of the chosen child one level up
        assert level_visits[lvl].sum() <= level_visits[lvl - 1].max()


def test_tree_agents_caps_the_levels():
    env = envs.MAPFEnv(_scenario(10))
    env.reset(seed=0)
    planner = hybrid.make_planner("subgoal_mamcts_plus", iterations=200, tree_agents=3)
    planner.act(env)
    tree = planner.last_result.tree
    assert len(tree.agents) == 3 and len(tree.followers) == 7
    assert sorted(np.concatenate([tree.agents, tree.followers]).tolist()) == list(range(10))
    assert tree.depth[: tree.size].max() >= 1  # with 3 levels the tree reaches past the first joint step
    check_invariants(tree)


def test_time_budget_stops_early():
    env = envs.MAPFEnv(_scenario(16, index=0))
    env.reset(seed=0)
    planner = hybrid.make_planner("mamcts", iterations=5000, time_budget=1e-6)
    _legal(env, planner.act(env))
    assert planner.last_result.iterations == FIRST_CHUNK
    check_invariants(planner.last_result.tree)


def test_time_budget_bounds_the_tree_and_grows_it_as_needed():
    env = envs.MAPFEnv(_scenario(8, index=0))
    env.reset(seed=0)
    huge = hybrid.make_planner("mamcts", iterations=10**9, time_budget=0.02)  # reserving 10**9 nodes: ~100 GB
    _legal(env, huge.act(env))
    assert huge.last_result.tree.capacity <= 2 * max(GROW_FROM, huge.last_result.iterations + 1)
    check_invariants(huge.last_result.tree)
    grown = hybrid.make_planner("mamcts", iterations=3 * GROW_FROM, time_budget=60.0, seed=4)
    fixed = hybrid.make_planner("mamcts", iterations=3 * GROW_FROM, seed=4)
    a, b = grown.act(env), fixed.act(env)  # the same search, its tree grown twice on the way
    assert grown.last_result.tree.capacity == fixed.last_result.tree.capacity == 3 * GROW_FROM + 1
    assert np.array_equal(a, b) and grown.last_result.iterations == 3 * GROW_FROM
    size = grown.last_result.tree.size
    assert np.array_equal(grown.last_result.tree.visits[:size], fixed.last_result.tree.visits[:size])
    check_invariants(grown.last_result.tree)


@pytest.mark.parametrize("name", ["joint_mcts", "subgoal_mamcts_plus"])
def test_reuse_tree_keeps_the_chosen_subtree(name):
    env = envs.MAPFEnv(_scenario(4, index=5))
    env.reset(seed=0)
    planner = hybrid.make_planner(name, iterations=200, reuse_tree=True, tree_agents=2)
    env.step(planner.act(env))
    first = planner.last_result
    kept = int(first.tree.visits[first.next_root]) if first.next_root >= 0 else 0
    planner.act(env)
    second = planner.last_result
    check_invariants(second.tree)
    if kept:
        assert second.tree.visits[0] == kept + 200 and second.tree.capacity > 201
    fresh = hybrid.make_planner(name, iterations=200, tree_agents=2)
    env.reset(seed=0)
    env.step(fresh.act(env))
    fresh.act(env)
    assert fresh.last_result.tree.visits[0] == 200


# --- the corridor: one agent must step aside ----------------------------------------------------------------

CORRIDOR = "##############\n#............#\n####.#########"  # one cell of side pocket at (2, 4)


def _corridor_csr(agent, seed: int) -> tuple[float, list, list]:
    sc = envs.Scenario(envs.Grid.from_string(CORRIDOR), [(1, 6), (1, 12)], [(1, 12), (1, 1)])
    env = envs.MAPFEnv(sc, max_episode_steps=64)
    env.reset(seed=seed)
    positions, active, info = _play(agent, env)
    validate_episode(env.world.free, env.world.goals, sc.starts, positions, active)
    return info["metrics"]["CSR"], positions, active


def test_corridor_is_solved_by_subgoal_mamcts_plus_and_not_by_astar():
    for seed in range(10):
        csr, _, _ = _corridor_csr(hybrid.make_planner("subgoal_mamcts_plus", seed=seed), seed)
        assert csr == 1.0, f"subgoal_mamcts_plus failed the corridor with seed {seed}"
    try:
        from policies import AStarPolicy
    except ImportError:
        pytest.skip("policies.AStarPolicy is not there yet")
    # A* replans around the other agent, finds no path and (the paper's rule) moves at random when stuck:
    # it gets through only when its random steps happen to take one agent back into the pocket in time
    solved = [_corridor_csr(AStarPolicy(seed=seed), seed)[0] for seed in range(10)]
    assert sum(solved) <= 5, f"A* solved the corridor for {sum(solved):.0f} of 10 seeds"
    assert solved[2] == 0.0


# --- memory -----------------------------------------------------------------------------------------------


def test_joint_mcts_memory_is_linear_in_the_iterations():
    sc = _scenario(16, index=0)
    env = envs.MAPFEnv(sc)
    env.reset(seed=0)
    n = sc.num_agents
    per_node = 10 * 8 + n  # ten int64 / float64 / uint64 arrays per node, and one int8 action per agent
    for iterations in (200, 1000):
        config = hybrid.PRESETS["joint_mcts"].replace(iterations=iterations, rollout_depth=8)
        search(env.world, env.get_state(), config, new_rng(0))  # compiled and cached before measuring
        tracemalloc.start()
        result = search(env.world, env.get_state(), config, new_rng(0))
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        tree = result.tree
        check_invariants(tree)
        assert tree.size == iterations + 1
        assert tree.nbytes() <= (iterations + 1) * per_node + 8 * (3 * n + 8)
        assert peak <= (iterations + 1) * (per_node + 40) + 200_000  # the tree, the path scratch, small arrays
        assert np.all(result.decided == env.get_state().active)


# --- Python evaluators -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_python_value_fn_gives_the_compiled_tree(name):
    """The split loop (compiled select, Python value, compiled backup) equals the all-compiled loop."""
    env = envs.MAPFEnv(_scenario(6))
    env.reset(seed=0)
    config = hybrid.PRESETS[name].replace(iterations=120)
    ranking = np.arange(6)[::-1].copy()
    fused = search(env.world, env.get_state(), config, new_rng(4), pibt_ranking=ranking)
    # the ranking given to RolloutValue, or else the search's own (LeafBatch.ranking)
    for value_fn in (RolloutValue(config, ranking), RolloutValue(config)):
        split = search(env.world, env.get_state(), config.replace(value_fn=value_fn), new_rng(4), pibt_ranking=ranking)
        for a, b in zip(fused.tree, split.tree):
            assert np.array_equal(a, b)
        assert np.array_equal(fused.action, split.action)


def test_a_planner_with_the_python_rollout_value_plays_the_compiled_episode():
    """The planner's per-episode PIBT order reaches a Python rollout through LeafBatch.ranking."""
    episodes = []
    for value_fn in (None, RolloutValue(hybrid.PRESETS["subgoal_mamcts_plus"])):
        env = envs.MAPFEnv(_scenario(8))
        env.reset(seed=3)
        planner = hybrid.make_planner("subgoal_mamcts_plus", iterations=60, seed=3, value_fn=value_fn)
        episodes.append(np.array(_play(planner, env, steps=6)[0]))
    assert np.array_equal(*episodes)


@pytest.mark.parametrize("name", ["joint_mcts", "subgoal_mamcts"])
def test_python_prior_steers_the_search(name):
    env = envs.MAPFEnv(_scenario(4, index=9))
    env.reset(seed=0)
    calls = []

    def prior(batch):
        calls.append(batch.size)
        assert sorted(batch.ranking) == [0, 1, 2, 3]  # every batch carries the search's PIBT order
        out = np.full((batch.size, 4, 5), 1e-3)
        out[:, :, 0] = 1.0  # strongly prefer waiting
        return out

    planner = hybrid.make_planner(name, iterations=150, prior_fn=prior, value_fn=lambda batch: np.zeros(batch.size))
    actions = planner.act(env)
    result = planner.last_result
    check_invariants(result.tree)
    assert calls and set(calls) == {1}
    decided = np.flatnonzero(result.decided)
    assert len(decided) and np.all(actions[decided] == 0)  # with zero values, the prior's favourite wins


def test_distance_tail_completes_a_lone_shortest_path_walk():
    """One agent on its shortest path (A* policy, no randomness): a 3-step rollout plus the distance tail
    scores exactly what the full rollout does, gamma^(d-1); without the tail it scores 0 (d > 3)."""
    env = envs.MAPFEnv(_scenario(1, index=2))
    env.reset(seed=0)
    state = env.get_state()
    dist = goal_distances(env.world.free, env.world.goals)
    d = int(dist[0][tuple(state.positions[0])])
    assert 3 < d < env.world.max_episode_steps
    base = hybrid.SearchConfig(rollout_policy="astar_subgoal", epsilon=0.0)

    def value(config, budget):
        batch = LeafBatch(
            world=env.world,
            dist=dist,
            positions=state.positions[None].copy(),
            active=state.active[None].copy(),
            subgoals=state.positions[None].copy(),
            step=np.array([state.step]),
            rng=new_rng(0),
            budget=np.array([budget]),
        )
        return float(RolloutValue(config)(batch)[0])

    full = value(base, env.world.max_episode_steps)
    assert np.isclose(full, base.gamma ** (d - 1))
    assert value(base, 3) == 0.0
    assert np.isclose(value(base.replace(rollout_tail="distance"), 3), full)
    with pytest.raises(ConfigError, match="rollout_tail must be one of"):
        base.replace(rollout_tail="astar")


def test_prior_mix_blends_in_the_uniform_over_valid_moves():
    prior = np.array([[0.0, 0.0, 1.0, 0.0, 0.0], [0.5, 0.5, 0.0, 0.0, 0.0]])
    valid = np.array([[True, True, True, False, False], [True, False, True, True, True]])
    assert np.allclose(masked_prior(prior, valid), [[0, 0, 1, 0, 0], [1, 0, 0, 0, 0]])
    mixed = masked_prior(prior, valid, 0.25)
    assert np.allclose(
        mixed, [[0.25 / 3, 0.25 / 3, 0.75 + 0.25 / 3, 0, 0], [0.75 + 0.25 / 4, 0, 0.25 / 4, 0.25 / 4, 0.25 / 4]]
    )
    assert np.allclose(masked_prior(prior, valid, 1.0), valid / valid.sum(axis=1, keepdims=True))
    with pytest.raises(ConfigError, match="prior_mix must be >= 0.0 and <= 1.0"):
        hybrid.make_planner("mamcts", prior_mix=1.5)
    with pytest.raises(ConfigError, match="first_play must be one of"):
        hybrid.make_planner("mamcts", first_play="optimistic")


def test_prior_temperature_sharpens_or_flattens_over_valid_moves():
    prior = np.array([[0.2, 0.6, 0.2, 0.0, 0.0], [0.5, 0.25, 0.25, 0.0, 0.0]])
    valid = np.array([[True, True, True, False, False], [True, True, False, True, True]])
    sharp = masked_prior(prior, valid, temperature=0.5)  # squares, renormalised over the valid moves
    assert np.allclose(
        sharp, [[0.04 / 0.44, 0.36 / 0.44, 0.04 / 0.44, 0, 0], [0.25 / 0.3125, 0.0625 / 0.3125, 0, 0, 0]]
    )
    allowed = valid & (prior > 0)  # a very high temperature: uniform over the valid moves the prior allows
    assert np.allclose(masked_prior(prior, valid, temperature=1e6), allowed / allowed.sum(1, keepdims=True), atol=1e-5)
    assert np.allclose(masked_prior(prior, valid, temperature=1.0), masked_prior(prior, valid))
    for bad in (0.0, -1.0):
        with pytest.raises(ConfigError, match="prior_temperature must be > 0.0"):
            hybrid.make_planner("mamcts", prior_temperature=bad)


def _peaked_wait_prior(batch):
    out = np.full((batch.size, batch.positions.shape[1], 5), 0.01)
    out[:, :, 0] = 0.96  # nearly all the mass on waiting
    return out


@pytest.mark.parametrize("overrides", [{"first_play": "parent"}, {"prior_mix": 0.5}, {"prior_temperature": 3.0}])
def test_first_play_and_prior_mix_open_moves_a_peaked_prior_hides(overrides):
    """With a peaked prior and first-play value 0 (the lowest normalised value), PUCT hardly leaves the
    favourite; first-play urgency, a mixed-in uniform prior or a flattening temperature let the root agent's
    other moves be tried."""
    env = envs.MAPFEnv(_scenario(6))
    env.reset(seed=0)
    config = hybrid.PRESETS["subgoal_mamcts_plus"].replace(iterations=300, leaf_batch=8, prior_fn=_peaked_wait_prior)
    root_children = []
    for cfg in (config, config.replace(**overrides)):
        runs = [search(env.world, env.get_state(), cfg, new_rng(3)) for _ in range(2)]
        for a, b in zip(runs[0].tree, runs[1].tree):
            assert np.array_equal(a, b)  # deterministic under a seed
        check_invariants(runs[0].tree)
        root_children.append(int(np.sum(runs[0].tree.children[0] >= 0)))
    plain, opened = root_children
    assert opened > plain


@pytest.mark.parametrize("leaf_batch", [4, 16])
def test_leaf_batches_keep_the_tree_sound_and_reproducible(leaf_batch):
    """Batched walks (virtual visits) with a Python value: every iteration backed up once, invariants hold,
    each evaluator call sees at most leaf_batch states, and the same seed gives the same tree."""
    env = envs.MAPFEnv(_scenario(6))
    env.reset(seed=0)
    config = hybrid.PRESETS["subgoal_mamcts_plus"].replace(iterations=200, leaf_batch=leaf_batch)
    sizes = []

    def value(batch):
        sizes.append(batch.size)
        return RolloutValue(config)(batch)

    asked = []

    def prior(batch):
        asked.append(batch.prior_agents)
        out = np.ones((batch.size, 6, 5))
        out[:, :, 0] = 3.0
        return out

    runs = [
        search(env.world, env.get_state(), config.replace(value_fn=value, prior_fn=prior), new_rng(2)) for _ in range(2)
    ]
    for a, b in zip(runs[0].tree, runs[1].tree):
        assert np.array_equal(a, b)
    tree = runs[0].tree
    check_invariants(tree)
    assert tree.visits[0] == 200 == runs[0].iterations
    assert max(sizes) <= leaf_batch and len(sizes) / 2 < 200 / leaf_batch * 1.5  # sizes: both runs
    # priors live in the rows of level-0 nodes: evaluated ones hold the masked prior, others stay 0.2
    n = 6
    level0 = [node for node in range(tree.size) if tree.level[node] == 0]
    evaluated = [node for node in level0 if not np.allclose(tree.prior[node * n : (node + 1) * n], 0.2)]
    assert evaluated == level0 and len(tree.agents) == 4
    roots = [agents for agents in asked if agents is None]  # each search's root: every agent's prior
    assert len(roots) == 2 and all(np.array_equal(agents, tree.agents) for agents in asked if agents is not None)
    assert all(
        np.allclose(tree.prior[node * n : (node + 1) * n], 0.2) for node in range(tree.size) if node not in level0
    )


def test_joint_tree_takes_no_leaf_batch():
    with pytest.raises(ConfigError, match="leaf_batch must be 1 with tree='joint'"):
        hybrid.make_planner("joint_mcts", leaf_batch=4)


def test_evaluator_errors_are_clear():
    env = envs.MAPFEnv(_scenario(3))
    env.reset(seed=0)
    with pytest.raises(EvaluatorError, match="value_fn"):
        hybrid.make_planner("mamcts", iterations=5, value_fn=lambda batch: np.zeros(3)).act(env)
    with pytest.raises(EvaluatorError, match="non-finite"):
        hybrid.make_planner("mamcts", iterations=5, value_fn=lambda batch: [np.nan]).act(env)
    with pytest.raises(EvaluatorError, match="prior_fn"):
        hybrid.make_planner("mamcts", iterations=5, prior_fn=lambda batch: np.ones((1, 3, 4))).act(env)


def test_search_checks_its_inputs():
    env = envs.MAPFEnv(_scenario(3))
    env.reset(seed=0)
    world, state, config = env.world, env.get_state(), hybrid.PRESETS["mamcts"].replace(iterations=5)
    for kwargs, what in (
        (dict(rng=np.zeros(1, np.int64)), "rng"),
        (dict(subgoals=np.zeros((2, 2))), "subgoals"),
        (dict(agents=[0, 0, 1]), "agents"),
        (dict(pibt_ranking=[0, 1, 1]), "pibt_ranking"),
    ):
        args = dict(rng=new_rng(0)) | kwargs
        rng = args.pop("rng")
        with pytest.raises(SearchInputError, match=what):
            search(world, state, config, rng, **args)
    with pytest.raises(SearchInputError, match="SearchConfig"):
        search(world, state, "mamcts", new_rng(0))


def test_episodes_depend_on_the_seed_only():
    """A new episode re-seeds the planner, as the tree-free policies do: episode order does not matter."""
    sc_a, sc_b = _scenario(5, index=1), _scenario(5, index=2)

    def first_actions(planner, sc):
        env = envs.MAPFEnv(sc)
        env.reset(seed=0)
        return [planner.act(env) for _ in range(1)][0], env

    planner = hybrid.make_planner("subgoal_mamcts_plus", iterations=80, seed=4)
    a_first, _ = first_actions(planner, sc_a)
    first_actions(planner, sc_b)
    a_again, env = first_actions(planner, sc_a)
    assert np.array_equal(a_first, a_again)
    with pytest.raises(ValueError, match="env"):
        planner.act("not an env")


def test_the_docs_examples_run(capsys):
    """docs/planners.md's Python examples run as written."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "docs" / "planners.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks
    for block in blocks:
        exec(compile(block, "docs/planners.md", "exec"), {})
    assert "unknown planner option" in capsys.readouterr().out
