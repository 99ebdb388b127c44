"""train.ppo: a tiny PPO run logs, checkpoints, exports a net the planners load, resumes, and keeps off the
suites' seeds (the single-agent view it trains in: tests/test_single_agent.py)."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402

import envs  # noqa: E402
from policies.network import PolicyValueNet, load_checkpoint, save_checkpoint  # noqa: E402
from train import ppo  # noqa: E402
from train.run import EXIT_INTERRUPTED  # noqa: E402
from train.single_agent import SingleAgentMAPFEnv  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SMALL = dict(size=(8, 10), num_agents=(2, 4))
TINY = [
    "--n-steps",
    "64",
    "--batch-size",
    "32",
    "--n-epochs",
    "1",
    "--max-size",
    "10",
    "--max-agents",
    "4",
    "--eval-episodes",
    "1",
    "--quiet",
]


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
        logits, value = net(torch.from_numpy(obs["obs"]).reshape(-1, 3, 11, 11), torch.from_numpy(obs["extra"]), legal)
    assert torch.allclose(raw[legal], logits[legal], atol=1e-6)
    assert torch.allclose(dist.probs, torch.softmax(logits, dim=1), atol=1e-6)
    assert torch.all(dist.probs[~legal] == 0) and torch.allclose(values, value, atol=1e-6)


def test_export_import_roundtrip():
    env = SingleAgentMAPFEnv(**SMALL)
    model = PPO(
        ppo.MaskedPolicy,
        env,
        n_steps=64,
        batch_size=32,
        device="cpu",
        policy_kwargs=ppo.policy_kwargs(PolicyValueNet().config),
    )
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


BAD_FLAGS = [
    ["--timesteps", "0"],
    ["--seed-start", "1999"],
    ["--others", "astar"],
    ["--resume"],
    ["--init", "/nonexistent/checkpoint"],
    ["--resume", "--init", "x"],
    ["--min-size", "12", "--max-size", "10"],
    ["--batch-size", "128", "--n-steps", "64"],
]


@pytest.mark.parametrize("flags", BAD_FLAGS)
def test_bad_flags_one_line_exit_2(flags, tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        ppo.main(["--out", str(tmp_path / "none"), *flags])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err


@pytest.mark.parametrize(
    "command", [[sys.executable, "-m", "train.ppo", "--help"], [sys.executable, "train/ppo.py", "--help"]]
)
def test_help_both_ways(command):
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=180)  # cold torch + SB3 import
    assert done.returncode == 0 and "--resume" in done.stdout and "--others" in done.stdout


class _Marker:
    """Unpickling this writes a file: what a crafted ppo.zip could do if a resume unpickled its data."""

    def __init__(self, path: str):
        self.path = path

    def __reduce__(self):
        return (Path.write_text, (Path(self.path), "ran"))


def _copy_run(run: Path, out: Path) -> Path:
    shutil.copytree(run, out)
    return out / "step_00000128"


def test_resume_never_unpickles_ppo_zip(run, tmp_path):
    """A ppo.zip whose data carries a pickle that runs code: the resume reads only the weights (before the fix,
    PPO.load ran it)."""
    import base64
    import pickle
    import zipfile

    last = _copy_run(run, tmp_path / "run")
    marker = tmp_path / "ran.txt"
    zip_path = last / ppo.SB3_FILE
    with zipfile.ZipFile(zip_path) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(members["data"])
    payload = base64.b64encode(pickle.dumps(_Marker(str(marker)))).decode()
    data["observation_space"] = {":type:": "<class 'object'>", ":serialized:": payload}
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(zip_path, "w") as archive:
        for name, blob in members.items():
            archive.writestr(name, blob)
    assert ppo.main(["--out", str(tmp_path / "run"), "--resume", "--timesteps", "64", *TINY]) == 0
    assert not marker.exists()
    resumed = load_checkpoint(tmp_path / "run" / "step_00000192")
    assert json.loads((tmp_path / "run" / "step_00000192" / "model.json").read_text())["extra"]["timesteps"] == 192
    assert sum(p.numel() for p in resumed.parameters()) > 0


def _damage_zip(last: Path) -> None:
    blob = (last / ppo.SB3_FILE).read_bytes()
    (last / ppo.SB3_FILE).write_bytes(blob[: len(blob) // 2])


def _extra_member(last: Path) -> None:
    import zipfile

    with zipfile.ZipFile(last / ppo.SB3_FILE, "a") as archive:
        archive.writestr("evil.pkl", b"x")


def _no_settings(last: Path) -> None:
    meta = json.loads((last / "model.json").read_text())
    del meta["extra"]["ppo"]
    (last / "model.json").write_text(json.dumps(meta))


def _bad_setting(last: Path) -> None:
    meta = json.loads((last / "model.json").read_text())
    meta["extra"]["ppo"]["n_steps"] = 1e12
    (last / "model.json").write_text(json.dumps(meta))


@pytest.mark.parametrize(
    "damage, message",
    [
        (_damage_zip, "is not a readable zip file"),
        (_extra_member, "is not a ppo.zip of train.ppo"),
        (_no_settings, "records no PPO settings"),
        (_bad_setting, "ppo.n_steps must be an integer in"),
    ],
)
def test_a_damaged_or_foreign_run_is_a_one_line_error_on_resume(run, tmp_path, capsys, damage, message):
    damage(_copy_run(run, tmp_path / "run"))
    with pytest.raises(SystemExit) as info:
        ppo.main(["--out", str(tmp_path / "run"), "--resume", "--timesteps", "64", *TINY])
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1 and message in err, err


def _edit_meta(last: Path, change) -> None:
    meta = json.loads((last / "model.json").read_text())
    change(meta)
    (last / "model.json").write_text(json.dumps(meta))


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda m: m["config"].update(obs_radius=10**6), "obs_radius must be in 0..32"),  # was 10.9 TiB of env
        (lambda m: m["config"].update(obs_radius=32, conv_channels=[1, 4096], hidden=4096), "MAX_PARAMETERS"),
        (lambda m: m.update(config=[1]), "a NetConfig must be a JSON object"),
        (lambda m: m.pop("config"), "has no 'config' entry"),
        (lambda m: m["extra"]["ppo"].update(n_steps=10**7), "GiB rollout buffer, more than MAX_ROLLOUT_BYTES"),
    ],
)
def test_a_tampered_model_json_on_resume_is_one_line_before_anything_is_built(run, tmp_path, capsys, change, message):
    _edit_meta(_copy_run(run, tmp_path / "run"), change)
    with pytest.raises(SystemExit) as info:
        ppo.main(["--out", str(tmp_path / "run"), "--resume", "--timesteps", "64", *TINY])
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1 and message in err, err


def test_a_radius_over_the_nets_bound_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        ppo.main(["--out", str(tmp_path / "run"), "--radius", "1000000", *TINY])
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1 and "--radius: must be in [0, 32]" in err


def _bomb_member(last: Path) -> None:
    """policy.pth replaced by 20 MB of zeros, deflated to a few KB."""
    import zipfile

    with zipfile.ZipFile(last / ppo.SB3_FILE) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    members["policy.pth"] = bytes(20 * 2**20)
    with zipfile.ZipFile(last / ppo.SB3_FILE, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, blob in members.items():
            archive.writestr(name, blob)


def _bomb_inside_policy(last: Path) -> None:
    """policy.pth a torch zip of its own whose one extra entry unpacks to 20 MB (the outer member is small)."""
    import io
    import zipfile

    with zipfile.ZipFile(last / ppo.SB3_FILE) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    inner = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(members["policy.pth"])) as old, zipfile.ZipFile(inner, "w") as new:
        for name in old.namelist():
            new.writestr(name, old.read(name))
        prefix = old.namelist()[0].split("/")[0]
        new.writestr(f"{prefix}/data/99", bytes(20 * 2**20), compress_type=zipfile.ZIP_DEFLATED)
    members["policy.pth"] = inner.getvalue()
    with zipfile.ZipFile(last / ppo.SB3_FILE, "w") as archive:
        for name, blob in members.items():
            archive.writestr(name, blob)


@pytest.mark.parametrize("damage", [_bomb_member, _bomb_inside_policy])
def test_a_ppo_zip_that_unpacks_beyond_the_model_is_refused_before_torch_reads_it(
    run, tmp_path, capsys, monkeypatch, damage
):
    damage(_copy_run(run, tmp_path / "run"))
    monkeypatch.setattr(torch, "load", lambda *a, **k: pytest.fail("torch.load ran"))
    with pytest.raises(SystemExit) as info:
        ppo.main(["--out", str(tmp_path / "run"), "--resume", "--timesteps", "64", *TINY])
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1 and "unpacks to 20,971,520 bytes" in err, err


def test_an_incomplete_newest_checkpoint_is_passed_over_in_one_warning_and_the_log_repeats_no_row(
    run, tmp_path, capsys
):
    """A save killed before ppo.zip: the resume says it passes over step_128, goes on from step_64, and the rows
    the first run wrote after step_64 (log.csv, eval.csv) are replaced, not repeated."""
    (_copy_run(run, tmp_path / "run") / ppo.SB3_FILE).unlink()
    capsys.readouterr()
    assert ppo.main(["--out", str(tmp_path / "run"), "--resume", "--timesteps", "64", *TINY]) == 0
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if line.startswith("warning: passing over")]
    assert len(warnings) == 1 and "step_00000128: missing ppo.zip" in warnings[0], err
    rows = read_csv(tmp_path / "run" / "log.csv")
    assert [int(r["time/total_timesteps"]) for r in rows] == [64, 128]
    assert [int(r["time/iterations"]) for r in rows] == [1, 2]  # counted across the runs
    assert [int(r["timesteps"]) for r in read_csv(tmp_path / "run" / "eval.csv")] == [0, 128]
