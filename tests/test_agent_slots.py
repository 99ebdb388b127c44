"""Shared-policy PPO (train.ppo --shared) and its agent-slots VecEnv (train.agent_slots): the slots hold the agents
of real episodes and show their features, rewards and dones as SB3 expects; same seed, same stream; a saved env
goes on exactly; a short run improves held-out success; a resumed run ends with the uninterrupted run's weights."""

from __future__ import annotations

import csv
import json
import warnings

import numpy as np
import pytest
import torch
from stable_baselines3.common.vec_env import VecCheckNan

from envs.settings import PAPER_SETTINGS, EnvSettings
from policies.features import agent_features
from policies.network import load_checkpoint
from train import ppo
from train.agent_slots import FREE, AgentSlotsVecEnv
from train.scenarios import ScenarioRanges

RANGES = ScenarioRanges(min_size=6, max_size=10, min_agents=2, max_agents=6)


def _env(slots: int = 16, seed: int = 0) -> AgentSlotsVecEnv:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SB3: the render_mode attribute
        return AgentSlotsVecEnv(slots, RANGES, PAPER_SETTINGS, seed_start=1_000_000, seed_count=1000, seed=seed)


def _actions(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.integers(0, 5, n)


def test_the_slots_show_real_episodes_and_count_every_agent_once():
    env = _env()
    checked = VecCheckNan(env, raise_exception=True)
    obs = checked.reset()
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(150):
        for episode in env._running:  # a slot shows its agent's own features
            features = agent_features(episode.env.world, episode.env.state, 5, episode.dist)
            for agent in np.flatnonzero(episode.slot != FREE):
                j = episode.slot[agent]
                assert env.owner[j] == agent
                assert np.array_equal(obs["obs"][j], features[0][agent].reshape(-1))
                assert np.array_equal(obs["legal"][j], features[2][agent].astype(np.int8))
        dead = env.owner == FREE
        assert (obs["legal"][dead] == [1, 0, 0, 0, 0]).all() and not obs["obs"][dead].any()
        for j in range(env.num_envs):
            assert env.observation_space.contains({k: v[j] for k, v in obs.items()})
        obs, rewards, dones, infos = checked.step(_actions(rng, env.num_envs))
        for j, info in enumerate(infos):
            if "episode" in info:  # an agent's end: done, once, success iff it arrived (reward 1)
                ended += 1
                assert dones[j] and info["is_success"] == (rewards[j] == 1.0)
                assert info["is_success"] != info.get("TimeLimit.truncated", False)
            elif not dead[j]:
                assert rewards[j] == 0.0 and not dones[j]
    assert ended > 20 and env.agent_steps > 0 and env.live_fraction > 0.5


def test_the_same_seed_gives_the_same_stream_and_a_saved_env_goes_on_exactly():
    a, b = _env(seed=3), _env(seed=3)
    oa, ob = a.reset(), b.reset()
    rng = np.random.default_rng(1)
    for _ in range(40):
        actions = _actions(rng, a.num_envs)
        (oa, ra, da, _), (ob, rb, db, _) = a.step(actions), b.step(actions)
        assert all(np.array_equal(oa[k], ob[k]) for k in oa) and np.array_equal(ra, rb) and np.array_equal(da, db)
    saved = json.loads(json.dumps(a.state_dict()))  # plain JSON
    c = _env(seed=99)
    c.reset()
    oc = c.load_state_dict(saved)
    assert all(np.array_equal(oa[k], oc[k]) for k in oa)
    for _ in range(60):
        actions = _actions(rng, a.num_envs)
        (oa, ra, da, _), (oc, rc, dc, _) = a.step(actions), c.step(actions)
        assert all(np.array_equal(oa[k], oc[k]) for k in oa) and np.array_equal(ra, rc) and np.array_equal(da, dc)
    with pytest.raises(ValueError, match="slots"):
        _env(slots=8).load_state_dict(saved)


@pytest.mark.parametrize(
    "change",
    [
        {"size": 10**6},  # a tampered slots.json asked for a million-cell-wide map before it was checked
        {"size": 11},
        {"num_agents": 10**6},
        {"kind": "maze"},
        {"size": "8"},
    ],
)
def test_a_saved_episode_outside_the_envs_ranges_is_refused_before_it_is_built(change, monkeypatch):
    env = _env()
    env.reset()
    saved = json.loads(json.dumps(env.state_dict()))
    saved["running"][0]["spec"].update(change)
    monkeypatch.setattr(AgentSlotsVecEnv, "_episode", lambda self, spec: pytest.fail(f"built {spec}"))
    with pytest.raises(ValueError, match="not one of this env's scenario ranges|not a saved agent-slots env"):
        env.load_state_dict(saved)


def test_bad_slot_settings_are_refused():
    with pytest.raises(ValueError, match="need that many slots"):
        AgentSlotsVecEnv(4, RANGES, PAPER_SETTINGS, seed_start=1_000_000, seed_count=10)
    with pytest.raises(ValueError, match="on_target"):
        AgentSlotsVecEnv(8, RANGES, EnvSettings(on_target="nothing"), seed_start=1_000_000, seed_count=10)


SHARED = ["--shared", "--slots", "32", "--max-agents", "4", "--max-size", "8", "--min-size", "6", "--quiet"]
SHARED += ["--n-steps", "16", "--batch-size", "256", "--eval-maps", "0", "--checkpoint-every", "512"]


def _eval_rows(out):
    with open(out / "eval.csv") as f:
        return [row for row in csv.DictReader(f) if row["set"] == "held-out scenarios"]


@pytest.mark.slow
def test_a_short_shared_run_improves_held_out_success(tmp_path):
    out = tmp_path / "run"
    status = ppo.main(
        ["--out", str(out), "--timesteps", "30000", "--eval-episodes", "16", "--shaping", "0.1", "--lr", "1e-3"]
        + SHARED
        + ["--checkpoint-every", "10240"]
    )
    assert status == 0
    rows = _eval_rows(out)
    assert int(rows[0]["timesteps"]) == 0
    assert float(rows[-1]["ISR"]) > float(rows[0]["ISR"]) + 0.2


def _log_rows(out):
    with open(out / "log.csv") as f:
        return list(csv.DictReader(f))


def test_a_resumed_shared_run_ends_with_the_uninterrupted_runs_weights(tmp_path):
    """b's newest checkpoint (1024) is one a killed save left incomplete: the resume goes on from 512, and the
    rows b's first run wrote after 512 are replaced, so b's logs are a's (log.csv: the columns a resume can
    reproduce; the first resumed row's train/ statistics come from the update the first run did)."""
    flags = ["--eval-episodes", "2", *SHARED]
    assert ppo.main(["--out", str(tmp_path / "a"), "--timesteps", "1536", *flags]) == 0
    assert ppo.main(["--out", str(tmp_path / "b"), "--timesteps", "1024", *flags]) == 0
    (tmp_path / "b" / "step_00001024" / "slots.json").unlink()
    assert ppo.main(["--out", str(tmp_path / "b"), "--timesteps", "1024", "--resume", *flags]) == 0
    a, b = (load_checkpoint(tmp_path / r / "step_00001536") for r in "ab")
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True))
    assert _eval_rows(tmp_path / "a") == _eval_rows(tmp_path / "b")
    rows_a, rows_b = _log_rows(tmp_path / "a"), _log_rows(tmp_path / "b")
    for key, expected in (("time/total_timesteps", ["512", "1024", "1536"]), ("time/iterations", ["1", "2", "3"])):
        assert [r[key] for r in rows_a] == [r[key] for r in rows_b] == expected
    trained = [k for k in rows_a[0] if k.startswith("train/")]
    for ra, rb in zip(rows_a, rows_b, strict=True):
        if rb["time/total_timesteps"] != "1024":
            assert [ra[k] for k in trained] == [rb[k] for k in trained]
    assert any(rows_b[-1][k] for k in trained)
    assert (tmp_path / "b" / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # the learning curve
    meta = json.loads((tmp_path / "b" / "step_00001536" / "model.json").read_text())
    assert meta["extra"]["shared"] is True and meta["extra"]["timesteps"] == 1536


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--slots", "2"], "--slots"),
        (["--batch-size", "100000"], "--batch-size"),
    ],
)
def test_bad_shared_flags_are_one_line_errors(tmp_path, capsys, flags, message):
    with pytest.raises(SystemExit) as exit_info:
        ppo.main(["--out", str(tmp_path / "x"), "--shared", *flags])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_resuming_in_the_other_mode_is_refused(tmp_path, capsys):
    flags = ["--eval-episodes", "0", *SHARED]
    assert ppo.main(["--out", str(tmp_path / "a"), "--timesteps", "512", *flags]) == 0
    with pytest.raises(SystemExit):
        ppo.main(["--out", str(tmp_path / "a"), "--timesteps", "512", "--resume", "--quiet"])
    assert "trained the other way" in capsys.readouterr().err


def test_a_damaged_slots_file_is_a_one_line_error_on_resume(tmp_path, capsys):
    flags = ["--eval-episodes", "0", *SHARED]
    assert ppo.main(["--out", str(tmp_path / "a"), "--timesteps", "512", *flags]) == 0
    (tmp_path / "a" / "step_00000512" / "slots.json").write_text('{"env": {"owner": [1, 2]}}')
    with pytest.raises(SystemExit) as exit_info:
        ppo.main(["--out", str(tmp_path / "a"), "--timesteps", "512", "--resume", *flags])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and "slots.json" in err and len(err.strip().splitlines()) == 1
