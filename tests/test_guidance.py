"""The network as the search's injected parts (hybrid.mcts.guidance): the evaluator's shapes, the network-guided
presets (legal, validator-clean, reproducible episodes), the network rollout, checkpoint errors, and the
command-line spec path."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import envs  # noqa: E402
import hybrid  # noqa: E402
from envs.grid_tables import goal_distances  # noqa: E402
from envs.rules import MOVES  # noqa: E402
from envs.validate import validate_episode  # noqa: E402
from hybrid.errors import ConfigError  # noqa: E402
from hybrid.eval.agents import make_agent  # noqa: E402
from hybrid.mcts.guidance import NetworkEvaluator, NetworkRollout  # noqa: E402
from hybrid.mcts.parts import LeafBatch  # noqa: E402
from policies import shipped  # noqa: E402
from policies.network import CheckpointError, NetConfig, PolicyValueNet, load_checkpoint, save_checkpoint  # noqa: E402

GUIDED = ["guided_mamcts", "nn_prior_mamcts", "nn_rollout_mamcts", "dagger_mamcts", "ppo_prior_mamcts"]


def _scenario(agents: int = 6) -> envs.Scenario:
    return envs.pogema_scenario(size=8, density=0.2, num_agents=agents, seed=1)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return save_checkpoint(
        tmp_path_factory.mktemp("net") / "untrained",
        PolicyValueNet(seed=7),
        extra_meta={"note": "untrained, for tests"},
    )


def _batch(env, size: int) -> LeafBatch:
    """`size` states: the env's current one and, after it, copies with agents shifted by legal moves."""
    world, state = env.world, env.get_state()
    rng = np.random.default_rng(0)
    positions, active = [state.positions.copy()], [state.active.copy()]
    for _ in range(size - 1):
        pos = positions[-1].copy()
        for i in range(len(pos)):
            r, c = pos[i] + MOVES[rng.integers(5)]
            if 0 <= r < world.free.shape[0] and 0 <= c < world.free.shape[1] and world.free[r, c]:
                pos[i] = (r, c)
        positions.append(pos)
        act = active[-1].copy()
        act[len(act) - 1] = False  # one state with a finished agent
        active.append(act)
    return LeafBatch(
        world=world,
        dist=goal_distances(world.free, world.goals),
        positions=np.stack(positions),
        active=np.stack(active),
        subgoals=np.stack(positions),
        step=np.zeros(size, np.int64),
        rng=np.zeros(1, np.uint64),
        budget=np.full(size, 10, np.int64),
    )


@pytest.mark.parametrize("size", [1, 4])
def test_evaluator_shapes_and_one_batched_pass(checkpoint, size):
    env = envs.MAPFEnv(_scenario(6))
    env.reset(seed=0)
    evaluator = NetworkEvaluator(checkpoint=checkpoint)
    batch = _batch(env, size)
    calls = []
    hook = evaluator.net.register_forward_hook(lambda module, args, out: calls.append(args[0].shape[0]))
    priors, values = evaluator.evaluate(batch)
    hook.remove()
    assert calls == [size * 6]  # all agents of all states in one forward pass
    assert priors.shape == (size, 6, 5) and priors.dtype == np.float64
    assert values.shape == (size,) and values.dtype == np.float64 and np.all(np.isfinite(values))
    np.testing.assert_allclose(priors.sum(axis=2), 1.0)
    for b in range(size):  # moves into walls or off the grid get probability 0
        for i, (r, c) in enumerate(batch.positions[b]):
            for a in range(1, 5):
                tr, tc = np.array([r, c]) + MOVES[a]
                if not (0 <= tr < 8 and 0 <= tc < 8 and env.world.free[tr, tc]):
                    assert priors[b, i, a] == 0.0
    # each state alone gives the same numbers as in the batch; the value is r_target / n * sum over active agents
    for b in range(size):
        one = LeafBatch(
            world=batch.world,
            dist=batch.dist,
            positions=batch.positions[b : b + 1],
            active=batch.active[b : b + 1],
            subgoals=batch.subgoals[b : b + 1],
            step=batch.step[b : b + 1],
            rng=batch.rng,
            budget=batch.budget[b : b + 1],
        )
        np.testing.assert_allclose(evaluator.prior(one)[0], priors[b], atol=1e-6)
        np.testing.assert_allclose(evaluator.value(one)[0], values[b], atol=1e-6)
    net = evaluator.net
    from policies.features import agent_features

    obs, extra, legal = agent_features(env.world, env.get_state(), 5)
    with torch.inference_mode():
        per_agent = net(torch.from_numpy(obs), torch.from_numpy(extra), torch.from_numpy(legal))[1].double().numpy()
    np.testing.assert_allclose(values[0], per_agent[batch.active[0]].sum() / 6, atol=1e-6)
    scaled = NetworkEvaluator(net, r_target=2.0).value(batch)
    np.testing.assert_allclose(scaled, 2.0 * values, atol=1e-9)


def _episode(name, checkpoint, seed, agents=6, steps=10):
    sc = _scenario(agents)
    env = envs.MAPFEnv(sc, max_episode_steps=steps)
    env.reset(seed=0)
    planner = hybrid.make_planner(name, checkpoint=checkpoint, iterations=50, seed=seed, settings=env.settings)
    positions, active, visits = [], [], []
    while True:
        actions = planner.act(env)
        state, free = env.get_state(), env.world.free
        assert actions.shape == (agents,) and actions.dtype == np.int64 and np.all((actions >= 0) & (actions < 5))
        for i in np.flatnonzero(state.active):
            r, c = state.positions[i] + MOVES[actions[i]]
            assert 0 <= r < free.shape[0] and 0 <= c < free.shape[1] and free[r, c]
        visits.append(planner.last_result.tree.visits.copy())
        _, _, terminated, truncated, info = env.step(actions)
        positions.append(info["positions"])
        active.append(info["active"])
        if terminated or truncated:
            break
    validate_episode(env.world.free, env.world.goals, sc.starts, positions, active)
    return positions, visits, planner


@pytest.mark.parametrize("name", GUIDED)
def test_guided_presets_play_valid_reproducible_episodes(name, checkpoint):
    first, second = _episode(name, checkpoint, seed=3), _episode(name, checkpoint, seed=3)
    assert all(np.array_equal(a, b) for a, b in zip(first[0], second[0]))
    assert all(np.array_equal(a, b) for a, b in zip(first[1], second[1]))
    config = first[2].config
    plus = hybrid.PRESETS["subgoal_mamcts_plus"]
    assert (config.tree_agents, config.rollout_policy, config.agent_order) == (plus.tree_agents, "pibt", "conflicts")
    assert config.leaf_batch == 16
    if name == "nn_rollout_mamcts":
        assert config.prior_fn is None and isinstance(config.value_fn, NetworkRollout)
        return
    assert callable(config.prior_fn) and first[2].last_result.tree.prior.shape[0] > 0
    if name == "guided_mamcts":
        assert isinstance(config.value_fn.__self__, NetworkEvaluator)
    else:
        assert config.value_fn is None  # rollouts kept


def test_ppo_prior_mamcts_is_nn_prior_mamcts_with_the_shipped_ppo_net():
    env = envs.MAPFEnv(envs.load_suite("cooperative-16x16")[1].first(6))
    env.reset(seed=0)
    preset = hybrid.make_planner("ppo_prior_mamcts", iterations=40, seed=0)
    meta = json.loads((shipped.PPO_CHECKPOINT / "model.json").read_text())
    assert "--shared" in meta["extra"]["command"]  # a net trained by train.ppo's shared mode
    same = hybrid.make_planner("nn_prior_mamcts", checkpoint=shipped.PPO_CHECKPOINT, iterations=40, seed=0)
    assert np.array_equal(preset.act(env), same.act(env))
    assert np.array_equal(preset.last_result.tree.prior, same.last_result.tree.prior)


def test_a_net_object_works_like_its_checkpoint(checkpoint):
    env = envs.MAPFEnv(_scenario(4))
    env.reset(seed=0)
    by_path = hybrid.make_planner("guided_mamcts", checkpoint=checkpoint, iterations=30, seed=1)
    by_net = hybrid.make_planner("guided_mamcts", net=PolicyValueNet(seed=7), iterations=30, seed=1)
    assert np.array_equal(by_path.act(env), by_net.act(env))
    assert np.array_equal(by_path.last_result.tree.visits, by_net.last_result.tree.visits)


def test_network_presets_need_a_network_and_others_take_none(checkpoint, tmp_path, monkeypatch):
    assert set(GUIDED) <= set(hybrid.PRESETS) and set(hybrid.NETWORK_PRESETS) == set(GUIDED)
    monkeypatch.setattr(shipped, "SHIPPED_CHECKPOINT", tmp_path / "absent")
    monkeypatch.setattr(shipped, "DATA", tmp_path / "absent")
    for name in GUIDED:
        with pytest.raises(ConfigError, match="needs a network: pass checkpoint=PATH.*lacks the shipped checkpoint"):
            hybrid.make_planner(name)
    with pytest.raises(ConfigError, match="not both"):
        hybrid.make_planner("guided_mamcts", checkpoint=checkpoint, net=PolicyValueNet(seed=0))
    with pytest.raises(ConfigError, match="takes no network"):
        hybrid.make_planner("subgoal_mamcts_plus", checkpoint=checkpoint)
    with pytest.raises(ConfigError, match="net must be a policies.PolicyValueNet"):
        hybrid.make_planner("nn_prior_mamcts", net="weights.pt")
    env = envs.MAPFEnv(_scenario(4))
    env.reset(seed=0)
    with pytest.raises(ConfigError, match="needs a network for its prior"):
        hybrid.Planner(hybrid.PRESETS["guided_mamcts"].replace(iterations=5)).act(env)


def test_missing_or_mismatched_checkpoints_say_what_is_wrong(tmp_path):
    with pytest.raises(CheckpointError, match="is not a directory"):
        hybrid.make_planner("guided_mamcts", checkpoint=tmp_path / "nowhere")
    bad = save_checkpoint(tmp_path / "small", PolicyValueNet(NetConfig(hidden=32), seed=0))
    meta = json.loads((bad / "model.json").read_text())
    meta["config"]["hidden"] = 64  # the weights are for 32
    (bad / "model.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="has shape"):
        hybrid.make_planner("nn_prior_mamcts", checkpoint=str(bad))


def test_without_torch_the_error_names_the_extra(monkeypatch, checkpoint):
    monkeypatch.setitem(sys.modules, "torch", None)
    monkeypatch.setitem(sys.modules, "policies.network", None)
    with pytest.raises(ImportError, match=r"pip install mapf-hybrid\[learn\]"):
        hybrid.make_planner("guided_mamcts", checkpoint=checkpoint)


def test_command_line_specs_pass_the_checkpoint_through(checkpoint, capsys, monkeypatch, tmp_path):
    from hybrid.eval.cli import main

    agent = make_agent(f"guided_mamcts:checkpoint={checkpoint},iterations=20", seed=0)
    assert agent.config.iterations == 20 and isinstance(agent.config.prior_fn.__self__, NetworkEvaluator)
    with monkeypatch.context() as patch:
        patch.setattr(shipped, "SHIPPED_CHECKPOINT", tmp_path / "absent")
        with pytest.raises(ValueError, match="needs a network"):
            make_agent("guided_mamcts:iterations=20", seed=0)
    assert main(["algos"]) == 0
    out = capsys.readouterr().out
    assert "guided_mamcts:" in out and "nn_prior_mamcts:" in out


def test_the_forward_pass_thread_setting_is_restored(checkpoint):
    env = envs.MAPFEnv(_scenario(4))
    env.reset(seed=0)
    before = torch.get_num_threads()
    seen = []
    evaluator = NetworkEvaluator(checkpoint=checkpoint)
    evaluator.net.register_forward_hook(lambda *_: seen.append(torch.get_num_threads()))
    evaluator.evaluate(_batch(env, 2))
    assert seen == [1] and torch.get_num_threads() == before
    with pytest.raises(ConfigError, match="threads"):
        NetworkEvaluator(checkpoint=checkpoint, threads=0)


def test_the_docs_example_runs():
    import re
    from pathlib import Path

    page = Path(__file__).resolve().parent.parent / "docs" / "guidance.md"
    blocks = re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)
    assert blocks
    for block in blocks:
        exec(compile(block, str(page), "exec"), {})


def test_prior_only_evaluator_runs_just_the_tree_agents(checkpoint):
    env = envs.MAPFEnv(_scenario(6))
    env.reset(seed=0)
    batch = _batch(env, 3)
    full = NetworkEvaluator(checkpoint=checkpoint)
    part = NetworkEvaluator(checkpoint=checkpoint, prior_only=True)
    rows = []
    part.net.register_forward_hook(lambda module, args, out: rows.append(len(args[0])))
    levels = np.array([4, 1])
    narrowed = LeafBatch(**{**batch.__dict__, "prior_agents": levels})
    priors, values = part.evaluate(narrowed)
    assert rows == [3 * len(levels)] and np.all(values == 0)
    assert np.allclose(priors[:, levels], full.prior(batch)[:, levels], atol=1e-6)
    assert np.allclose(np.delete(priors, levels, axis=1), 0.2)


def _one_agent_world_and_constant_net(rows: str, goal: tuple[int, int], action: int):
    """A one-agent world starting at (0, 0) and a net whose policy always picks `action`."""
    env = envs.MAPFEnv(envs.Scenario(envs.Grid.from_string(rows), [(0, 0)], [goal]))
    env.reset(seed=0)
    net = PolicyValueNet(seed=0)
    with torch.no_grad():
        for param in net.parameters():
            param.zero_()
        net.policy_head.bias[action] = 50.0
    return env.world, net


def test_network_rollout_scores_a_state_the_net_solves(checkpoint):
    """One agent one step from its goal, a net that always moves there: the rollout returns r_target / n at
    once; a finished state is worth 0."""
    world, net = _one_agent_world_and_constant_net("...\n...", (0, 1), 4)  # "right"
    config = hybrid.PRESETS["nn_rollout_mamcts"].replace(value_fn=None, r_subgoal=0.0)
    rollout = NetworkRollout(NetworkEvaluator(net), config)
    batch = LeafBatch(
        world=world,
        dist=goal_distances(world.free, world.goals),
        positions=np.array([[[0, 0]], [[0, 1]]]),
        active=np.array([[True], [False]]),
        subgoals=np.array([[[0, 1]], [[0, 1]]]),
        step=np.zeros(2, np.int64),
        rng=np.zeros(1, np.uint64),
        budget=np.array([5, 5]),
    )
    assert np.allclose(rollout(batch), [1.0, 0.0])


def test_without_a_checkpoint_the_shipped_one_is_used(checkpoint, monkeypatch):
    monkeypatch.setattr(shipped, "SHIPPED_CHECKPOINT", checkpoint)
    env = envs.MAPFEnv(_scenario(4))
    env.reset(seed=0)
    default = hybrid.make_planner("nn_prior_mamcts", iterations=30, seed=1)
    explicit = hybrid.make_planner("nn_prior_mamcts", checkpoint=checkpoint, iterations=30, seed=1)
    assert np.array_equal(default.act(env), explicit.act(env))
    assert np.array_equal(default.last_result.tree.prior, explicit.last_result.tree.prior)
    learned = make_agent("learned", seed=0)
    reference = load_checkpoint(checkpoint)
    assert all(torch.equal(a, b) for a, b in zip(learned.net.state_dict().values(), reference.state_dict().values()))


def test_the_shipped_checkpoint_works_right_after_install(tmp_path, capsys):
    from hybrid.eval.cli import main

    path = shipped.shipped_checkpoint()
    assert path is not None, f"the shipped checkpoint is missing from {shipped.SHIPPED_CHECKPOINT}"
    assert sum(f.stat().st_size for f in path.iterdir()) < 5_000_000
    meta = json.loads((path / "model.json").read_text())
    assert "train/imitate.py" in meta["extra"]["command"] and meta["extra"]["expert"] == "mcts"
    load_checkpoint(path)
    assert (
        main(
            [
                "eval",
                "--suite",
                "cooperative-16x16",
                "--agents",
                "3",
                "--maps",
                "1",
                "--no-progress",
                "--algos",
                "guided_mamcts:iterations=10",
                "learned",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    assert "guided_mamcts:iterations=10" in capsys.readouterr().out


def test_dagger_mamcts_is_nn_prior_mamcts_with_the_dagger_net_made_for_200_iterations():
    env = envs.MAPFEnv(envs.load_suite("labmaze-15x15")[0].first(6))
    env.reset(seed=0)
    preset = hybrid.make_planner("dagger_mamcts", iterations=40, seed=0)
    config = preset.config
    assert hybrid.PRESETS["dagger_mamcts"].iterations == 200
    assert (config.prior_temperature, config.rollout_tail, config.leaf_batch) == (1.5, "distance", 16)
    assert config.prior_fn.__self__.net.config == load_checkpoint(shipped.DAGGER_CHECKPOINT).config
    same = hybrid.make_planner(
        "nn_prior_mamcts",
        checkpoint=shipped.DAGGER_CHECKPOINT,
        iterations=40,
        seed=0,
        prior_temperature=1.5,
        rollout_tail="distance",
    )
    assert np.array_equal(preset.act(env), same.act(env))
    assert np.array_equal(preset.last_result.tree.prior, same.last_result.tree.prior)
    default_net = hybrid.make_planner(
        "nn_prior_mamcts", iterations=40, seed=0, prior_temperature=1.5, rollout_tail="distance"
    )
    default_net.act(env)
    assert not np.array_equal(preset.last_result.tree.prior, default_net.last_result.tree.prior)  # guided-v1
    assert shipped.shipped_checkpoint("dagger-v1") == shipped.DAGGER_CHECKPOINT
    assert shipped.shipped_checkpoint("absent-v9") is None


def test_the_dagger_checkpoint_ships_and_guides_the_search():
    path = shipped.DAGGER_CHECKPOINT
    assert (path / "model.pt").is_file() and sum(f.stat().st_size for f in path.iterdir()) < 5_000_000
    extra = json.loads((path / "model.json").read_text())["extra"]
    assert "--roll-in" in extra["command"] and extra["expert"] == "mcts"
    env = envs.MAPFEnv(envs.load_suite("labmaze-15x15")[0].first(6))
    env.reset(seed=0)
    planner = hybrid.make_planner("nn_prior_mamcts", checkpoint=path, iterations=50, seed=0)
    actions = planner.act(env)
    assert actions.shape == (6,) and np.array_equal(
        actions, hybrid.make_planner("nn_prior_mamcts", checkpoint=path, iterations=50, seed=0).act(env)
    )


FORKED_EVAL = """
import sys
from hybrid.eval.agents import make_agent
from envs.settings import EnvSettings
from hybrid.eval.evaluate import EvalPlan, run_evaluation
spec = "nn_prior_mamcts:checkpoint=" + sys.argv[1] + ",iterations=10"
make_agent(spec, seed=0)  # what `mapf-hybrid eval` does before the workers fork
plan = EvalPlan(suite="cooperative-16x16", maps=2, agents=(3,), algos=(spec,), seed=0, settings=EnvSettings())
print(len(run_evaluation(plan, sys.argv[2], workers=2, progress=False).records))
"""


def test_forked_eval_workers_run_after_the_parent_built_a_network(checkpoint, tmp_path):
    """A parent whose torch started its thread pool deadlocked forked workers; nets are built on one thread."""
    import subprocess

    done = subprocess.run(
        [sys.executable, "-c", FORKED_EVAL, str(checkpoint), str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split()[-1] == "2"


def test_network_rollout_ends_with_the_distance_tail(checkpoint):
    """A net that only waits: no goal reward within the budget; the distance tail adds gamma^(d-1) / n for
    the agent d steps from its goal, as the compiled rollout's tail does."""
    world, net = _one_agent_world_and_constant_net(".....\n.....", (0, 4), 0)  # "wait"
    batch = LeafBatch(
        world=world,
        dist=goal_distances(world.free, world.goals),
        positions=np.array([[[0, 0]]]),
        active=np.array([[True]]),
        subgoals=np.array([[[0, 4]]]),
        step=np.zeros(1, np.int64),
        rng=np.zeros(1, np.uint64),
        budget=np.array([3]),
    )
    config = hybrid.PRESETS["nn_rollout_mamcts"].replace(value_fn=None, r_subgoal=0.0)
    assert NetworkRollout(NetworkEvaluator(net), config)(batch)[0] == 0.0
    tailed = NetworkRollout(NetworkEvaluator(net), config.replace(rollout_tail="distance"))(batch)[0]
    assert np.isclose(tailed, config.gamma**3 * config.gamma ** (4 - 1))
