"""envs.single_agent and train.ppo: the single-agent view passes the checkers and is seeded; a tiny PPO run
logs, checkpoints, exports a net the planners load, resumes, and keeps off the suites' seeds."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

import gymnasium  # noqa: E402
import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402

import envs  # noqa: E402
from envs.single_agent import ENV_ID, SingleAgentMAPFEnv  # noqa: E402
from policies.network import PolicyValueNet, load_checkpoint, save_checkpoint  # noqa: E402
from train import ppo  # noqa: E402
from train.run import EXIT_INTERRUPTED  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SMALL = dict(size=(8, 10), num_agents=(2, 4))
TINY = ["--n-steps", "64", "--batch-size", "32", "--n-epochs", "1", "--max-size", "10", "--max-agents", "4",
        "--eval-episodes", "1", "--quiet"]


def test_view_passes_both_checkers_without_warnings():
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
        with pytest.raises(ValueError, match="suites"):
            SingleAgentMAPFEnv(seed_start=bad)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ppo")
    assert ppo.main(["--out", str(out), "--timesteps", "128", "--checkpoint-every", "64", *TINY]) == 0
    return out


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_logs_and_checkpoints(run):
    assert tuple(read_csv(run / "log.csv")[0]) == ppo.CSV_COLUMNS
    assert [int(r["time/total_timesteps"]) for r in read_csv(run / "log.csv")] == [64, 128]
    assert [int(r["timesteps"]) for r in read_csv(run / "eval.csv")] == [0, 128]
    assert len(list((run / "tb").glob("events.out.tfevents.*"))) == 1
    assert sorted(p.name for p in run.glob("step_*")) == ["step_00000064", "step_00000128"]
    meta = json.loads((run / "step_00000128" / "model.json").read_text())["extra"]
    assert meta["timesteps"] == 128 and meta["seed"] == 0 and "train.ppo" in meta["command"]
    assert meta["scenario_seeds"][0] >= 2000


def test_export_loads_in_the_guided_planner(run):
    import hybrid

    path = run / "step_00000128"
    assert load_checkpoint(path).config.obs_radius == 5
    planner = hybrid.make_planner("guided_mamcts", checkpoint=path, iterations=20)
    env = envs.MAPFEnv(envs.pogema_scenario(size=8, density=0.2, num_agents=3, seed=5000))
    env.reset(seed=0)
    action = planner.act(env)
    assert action.shape == (3,) and env.action_space.contains(action)


def test_exported_net_matches_the_sb3_policy(run):
    path = run / "step_00000128"
    model = PPO.load(path / ppo.SB3_FILE, device="cpu")
    net = load_checkpoint(path)
    env = SingleAgentMAPFEnv(**SMALL)
    batch = [env.reset(seed=s)[0] for s in range(6)]
    obs = {k: np.stack([b[k] for b in batch]) for k in batch[0]}
    tensors, _ = model.policy.obs_to_tensor(obs)
    legal = torch.from_numpy(obs["legal"].astype(bool))
    assert not legal.all()  # some of these starts have a wall or border beside them
    with torch.no_grad():
        latent = model.policy.mlp_extractor.forward_actor(model.policy.extract_features(tensors))
        raw = model.policy.action_net(latent)  # SB3's logits before its mask
        dist = model.policy.get_distribution(tensors).distribution
        values = model.policy.predict_values(tensors).squeeze(1)
        logits, value = net(torch.from_numpy(obs["obs"]).reshape(-1, 3, 11, 11), torch.from_numpy(obs["extra"]),
                            legal)
    assert torch.allclose(raw[legal], logits[legal], atol=1e-6)
    assert torch.allclose(dist.probs, torch.softmax(logits, dim=1), atol=1e-6)
    assert torch.all(dist.probs[~legal] == 0) and torch.allclose(values, value, atol=1e-6)


def test_export_import_roundtrip():
    env = SingleAgentMAPFEnv(**SMALL)
    model = PPO(ppo.MaskedPolicy, env, n_steps=64, batch_size=32, device="cpu",
                policy_kwargs=ppo.policy_kwargs(PolicyValueNet().config))
    net = PolicyValueNet(seed=7)
    ppo.import_net(model, net)
    exported = ppo.export_net(model).state_dict()
    assert exported.keys() == net.state_dict().keys()
    assert all(torch.equal(exported[k], v) for k, v in net.state_dict().items())


def test_resume_continues_timesteps(run, tmp_path):
    out = tmp_path / "resumed"
    shutil.copytree(run, out)
    assert ppo.main(["--out", str(out), "--resume", "--timesteps", "64", *TINY]) == 0
    assert [int(r["time/total_timesteps"]) for r in read_csv(out / "log.csv")] == [64, 128, 192]
    assert json.loads((out / "step_00000192" / "model.json").read_text())["extra"]["timesteps"] == 192
    assert PPO.load(out / "step_00000192" / ppo.SB3_FILE, device="cpu").num_timesteps == 192


def test_init_from_checkpoint_and_same_seed_same_weights(tmp_path):
    init = save_checkpoint(tmp_path / "init", PolicyValueNet(seed=3))
    flags = ["--timesteps", "64", "--init", str(init), *TINY[:-3], "--eval-episodes", "0", "--quiet"]
    for name in ("a", "b"):
        assert ppo.main(["--out", str(tmp_path / name), *flags]) == 0
    a, b = (load_checkpoint(tmp_path / name / "step_00000064").state_dict() for name in ("a", "b"))
    assert all(torch.equal(a[k], b[k]) for k in a)
    start = PolicyValueNet(seed=3).state_dict()  # one small PPO update moves the weights only a little
    assert max(float((a[k] - start[k]).abs().max()) for k in a) < 0.05


def test_ctrl_c_saves_and_exits_130(tmp_path, monkeypatch):
    calls = {"n": 0}
    original = ppo.ProgressAndCheckpoints._on_step

    def interrupt_at_40(self):
        calls["n"] += 1
        if calls["n"] == 40:
            raise KeyboardInterrupt
        return original(self)

    monkeypatch.setattr(ppo.ProgressAndCheckpoints, "_on_step", interrupt_at_40)
    assert ppo.main(["--out", str(tmp_path), "--timesteps", "128", *TINY]) == EXIT_INTERRUPTED
    saved = sorted(p.name for p in tmp_path.glob("step_*"))
    assert saved == ["step_00000040"] and (tmp_path / "step_00000040" / ppo.SB3_FILE).is_file()


BAD_FLAGS = [["--timesteps", "0"], ["--seed-start", "1999"], ["--others", "astar"], ["--resume"],
             ["--init", "/nonexistent/checkpoint"], ["--resume", "--init", "x"],
             ["--min-size", "12", "--max-size", "10"], ["--batch-size", "128", "--n-steps", "64"]]


@pytest.mark.parametrize("flags", BAD_FLAGS)
def test_bad_flags_one_line_exit_2(flags, tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        ppo.main(["--out", str(tmp_path / "none"), *flags])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err


@pytest.mark.parametrize("command", [[sys.executable, "-m", "train.ppo", "--help"],
                                     [sys.executable, "train/ppo.py", "--help"]])
def test_help_both_ways(command):
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=180)  # cold torch + SB3 import
    assert done.returncode == 0 and "--resume" in done.stdout and "--others" in done.stdout
