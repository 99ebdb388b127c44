"""The learned linear rollout policy (policies.linear_policy): compiled features and actions against the plain
numpy and torch evaluations of the same weights, the draws against the plain-Python generator, the policy inside
the compiled search, its checkpoints, and the imitation script (train.rollout_imitate)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
import hybrid
from envs.grid_tables import goal_distances
from envs.random import new_rng, py_random_u64
from hybrid.mcts.rollouts import LINEAR, LINEAR_PIBT, PIBT, make_policy_scratch, policy_actions
from hybrid.mcts.sim import make_sim_world
from policies import LinearPolicy, PolicyError, load_linear, save_linear
from policies.linear_policy import (
    NOBODY,
    NUM_FEATURES,
    joint_features,
    linear_actions,
    linear_keys,
    reference_features,
    reference_probabilities,
)
from policies.shipped import LINEAR_CHECKPOINT
from tests.test_mcts_kernels import _states
from train import rollout_imitate

WEIGHTS = st.lists(st.floats(-3.0, 3.0), min_size=NUM_FEATURES, max_size=NUM_FEATURES).map(np.array)


def _everyone(n):
    """The agent lists of "every agent, in index order": all of them, then none."""
    return np.arange(n, dtype=np.int64), np.zeros(0, dtype=np.int64)


def _occupancy(free):
    return np.full(free.size, NOBODY, dtype=np.int64)


@settings(max_examples=150, deadline=None)
@given(_states(), WEIGHTS)
def test_compiled_features_and_greedy_actions_equal_the_numpy_and_torch_evaluations(case, weights):
    free, goals, positions, active, _ = case
    dist = goal_distances(free, goals)
    n = len(goals)
    out, legal = np.zeros((n, 5, NUM_FEATURES)), np.zeros((n, 5), dtype=bool)
    joint_features(free, dist, positions, goals, active, _occupancy(free), out, legal)
    actions = np.full(n, 9, dtype=np.int64)
    linear_actions(
        free,
        dist,
        _occupancy(free),
        positions,
        goals,
        active,
        *_everyone(n),
        weights,
        True,
        new_rng(0),
        np.zeros(5),
        actions,
    )
    for i in range(n):
        if not active[i]:
            assert not legal[i].any() and actions[i] == 0
            continue
        expected = reference_features(free, dist, positions, goals, active, i)
        assert np.array_equal(legal[i], ~np.isnan(expected[:, 0]))
        assert np.allclose(out[i][legal[i]], expected[legal[i]])
        scores = torch.where(
            torch.as_tensor(legal[i]), torch.as_tensor(out[i]) @ torch.as_tensor(weights), torch.tensor(-torch.inf)
        )
        best = scores.max()
        assert actions[i] == int(torch.nonzero(scores == best)[0, 0])  # the first of the best, as torch sees it


@settings(max_examples=100, deadline=None)
@given(_states(), WEIGHTS, st.integers(0, 2**32))
def test_sampled_actions_follow_the_softmax_with_the_plain_python_generator(case, weights, seed):
    free, goals, positions, active, _ = case
    dist = goal_distances(free, goals)
    n = len(goals)
    rng = new_rng(seed)
    actions = np.zeros(n, dtype=np.int64)
    linear_actions(
        free, dist, _occupancy(free), positions, goals, active, *_everyone(n), weights, False, rng, np.zeros(5), actions
    )
    twin = [int(new_rng(seed)[0])]
    for i in range(n):
        if not active[i]:
            assert actions[i] == 0
            continue
        p = reference_probabilities(reference_features(free, dist, positions, goals, active, i), weights)
        if (p > 0).sum() == 1:
            assert actions[i] == int(np.argmax(p))
            continue
        u = (py_random_u64(twin) >> 11) * (1.0 / 9007199254740992.0)
        edges = np.cumsum(p)
        expected = min(int(np.searchsorted(edges, u, side="right")), int(np.flatnonzero(p > 0)[-1]))
        near_edge = np.isclose(edges, u, rtol=0, atol=1e-9).any()  # summation order may flip a tie at an edge
        assert actions[i] == expected or near_edge
    assert rng[0] == np.uint64(twin[0])


@settings(max_examples=50, deadline=None)
@given(_states(), WEIGHTS, st.integers(0, 2**32))
def test_the_searchs_policy_code_gives_the_listed_agents_the_policys_actions(case, weights, seed):
    free, goals, positions, active, _ = case
    n = len(goals)
    world = make_sim_world(free, goals, goal_distances(free, goals))
    agents = np.arange(n, dtype=np.int64)
    got = np.full(n, 7, dtype=np.int64)
    ps = make_policy_scratch(*free.shape, n, None, weights)
    policy_actions(LINEAR, world, positions, active, agents, 0, n, world.nobody, 0.0, new_rng(seed), ps, got)
    expected = np.zeros(n, dtype=np.int64)
    linear_actions(
        free,
        world.dist,
        _occupancy(free),
        positions,
        goals,
        active,
        *_everyone(n),
        weights,
        False,
        new_rng(seed),
        np.zeros(5),
        expected,
    )
    assert np.array_equal(got, expected)
    assert (ps.pibt.occupied_now == NOBODY).all()  # the scratch map is left clean


@settings(max_examples=100, deadline=None)
@given(_states(), WEIGHTS)
def test_linear_pibt_keys_are_the_negated_scores_of_the_numpy_twin(case, weights):
    free, goals, positions, active, _ = case
    n = len(goals)
    dist = goal_distances(free, goals)
    keys = np.full((n, 5), 7.0)
    occupancy = _occupancy(free)
    linear_keys(free, dist, occupancy, positions, goals, active, weights, keys)
    assert (occupancy == NOBODY).all()
    for i in range(n):
        if not active[i]:
            assert (keys[i] == 7.0).all()  # inactive agents are not scored
            continue
        table = reference_features(free, dist, positions, goals, active, i)
        legal = ~np.isnan(table[:, 0])
        assert np.allclose(keys[i, legal], -(table[legal] @ weights)) and np.isinf(keys[i, ~legal]).all()


PROGRESS_ONLY = np.eye(NUM_FEATURES)[0]  # score = distance progress: PIBT's own candidate order


@settings(max_examples=60, deadline=None)
@given(_states(), st.integers(0, 2**32), st.integers(0, 3))
def test_linear_pibt_with_progress_only_weights_is_pibt_move_for_move_and_draw_for_draw(case, seed, listed):
    """Scores w . phi = distance progress order candidates as PIBT's distance does, and equal keys draw alike."""
    free, goals, positions, active, _ = case
    n = len(goals)
    world = make_sim_world(free, goals, goal_distances(free, goals))
    agents = np.arange(min(listed, n) if listed else n, dtype=np.int64)
    ranking = np.random.default_rng(seed).permutation(n).astype(np.int64)
    out = {}
    for code in (PIBT, LINEAR_PIBT):
        actions = np.arange(n, dtype=np.int64) % 5  # the unlisted agents' given actions
        rng = new_rng(seed)
        ps = make_policy_scratch(*free.shape, n, ranking, PROGRESS_ONLY)
        policy_actions(code, world, positions, active, agents, 0, len(agents), world.nobody, 0.0, rng, ps, actions)
        out[code] = (actions, rng.copy())
        assert (ps.pibt.occupied_now == NOBODY).all() and (ps.pibt.occupied_next == NOBODY).all()
    assert np.array_equal(out[PIBT][0], out[LINEAR_PIBT][0]) and np.array_equal(out[PIBT][1], out[LINEAR_PIBT][1])


def _trajectory(sc, agent):
    env = envs.MAPFEnv(sc, **agent.settings.env_kwargs())
    env.reset(seed=0)
    steps = []
    while True:
        _, _, terminated, truncated, info = env.step(agent.act(env))
        steps.append(info["positions"].tolist())
        if terminated or truncated:
            return steps


def test_linear_pibt_search_with_progress_only_weights_equals_the_pibt_search(tmp_path):
    save_linear(tmp_path / "progress", PROGRESS_ONLY)
    sc = envs.pogema_scenario(size=10, density=0.3, num_agents=8, seed=4)
    pibt = _trajectory(sc, hybrid.make_agent("subgoal_mamcts_plus:iterations=60", seed=2))
    learned = f"linear_pibt_mamcts:iterations=60,rollout_weights={tmp_path / 'progress'}"
    assert _trajectory(sc, hybrid.make_agent(learned, seed=2)) == pibt
    assert _trajectory(sc, hybrid.make_agent("linear_pibt_mamcts:iterations=60", seed=2)) != pibt  # linear-v1's


def test_the_shipped_weights_load_and_bad_checkpoints_are_refused(tmp_path):
    weights = load_linear(LINEAR_CHECKPOINT)
    assert weights.shape == (NUM_FEATURES,) and weights[0] > 0  # getting closer is preferred
    save_linear(tmp_path / "ok", weights, {"note": "copy"})
    assert np.array_equal(load_linear(tmp_path / "ok"), weights)
    body = json.loads((tmp_path / "ok" / "model.json").read_text())
    cases = {
        "kind": {**body, "kind": "torch"},
        "version": {**body, "version": 99},
        "size": {**body, "weights": body["weights"][:-1]},
        "nan": {**body, "weights": [float("nan")] * NUM_FEATURES},
    }
    for name, bad in cases.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "model.json").write_text(json.dumps(bad).replace("NaN", '"nan"'))
        with pytest.raises(PolicyError):
            load_linear(tmp_path / name)
    with pytest.raises(PolicyError, match="cannot read"):
        load_linear(tmp_path / "missing")
    with pytest.raises(hybrid.ConfigError, match="rollout_weights"):
        hybrid.make_planner("linear_rollout_mamcts", rollout_weights=str(tmp_path / "missing"))


def test_the_linear_presets_and_the_policy_alone_play_valid_reproducible_episodes():
    from tests.test_lacam import play

    sc = envs.pogema_scenario(size=10, density=0.2, num_agents=6, seed=3)
    for spec in ("linear_rollout_mamcts:iterations=40", "linear", "linear:greedy=true"):
        agents = [hybrid.make_agent(spec, seed=1) for _ in range(2)]
        assert play(sc, agents[0]) == play(sc, agents[1])
    assert isinstance(hybrid.make_agent("linear", seed=0), LinearPolicy)


def test_a_short_imitation_run_beats_uniform_weights_on_held_out_states(tmp_path):
    status = rollout_imitate.main(
        ["--out", str(tmp_path / "run"), "--episodes", "20", "--eval-episodes", "8", "--iterations", "20"]
        + ["--expert", "pibt", "--no-progress", "--max-agents", "8"]
    )
    assert status == 0
    rows = (tmp_path / "run" / "log.csv").read_text().splitlines()
    assert rows[0].split(",")[:4] == ["iteration", "loss", "train_agreement", "heldout_agreement"]
    assert float(rows[-1].split(",")[3]) > 0.5  # uniform weights pick the expert's move far less often
    meta = json.loads((tmp_path / "run" / "model.json").read_text())["meta"]
    assert meta["expert"] == "pibt" and meta["samples"] > 0
    with pytest.raises(SystemExit) as exit_info:  # a seed of the suites' ranges: a one-line usage error
        rollout_imitate.main(["--out", str(tmp_path / "x"), "--seed-start", "5"])
    assert exit_info.value.code == 2
