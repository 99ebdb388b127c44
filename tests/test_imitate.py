"""train.imitate: a tiny imitation run learns, checkpoints, resumes, logs, and keeps off the suites' seeds."""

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

from policies.network import load_checkpoint  # noqa: E402
from train import imitate  # noqa: E402
from train.data import arrival_values  # noqa: E402
from train.run import OPTIMIZER_FILE  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TINY = ["--scenarios", "3", "--max-size", "10", "--max-agents", "6", "--batch-size", "32", "--quiet"]


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("imitate")
    assert imitate.main(["--out", str(out), "--epochs", "2", *TINY]) == 0
    return out


def read_log(out: Path) -> list[dict]:
    with open(out / "log.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def test_loss_falls_and_csv_has_columns(run):
    with open(run / "log.csv", newline="") as handle:
        assert tuple(next(csv.reader(handle))) == imitate.CSV_COLUMNS
    rows = read_log(run)
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert float(rows[-1]["loss"]) < float(rows[0]["loss"])
    assert all(0.0 <= float(r["accuracy"]) <= 1.0 for r in rows)
    assert any((run / "tb").iterdir())


def test_checkpoint_loads_with_metadata(run):
    net = load_checkpoint(run / "epoch_0002")
    assert net.config.obs_radius == 5
    extra = json.loads((run / "epoch_0002" / "model.json").read_text())["extra"]
    assert extra["epoch"] == 2 and extra["expert"] == "pibt" and extra["dataset_size"] > 0
    assert extra["scenario_seeds"][0] >= imitate.SEED_START
    assert (run / "epoch_0002" / OPTIMIZER_FILE).is_file()


def test_dataset_targets_and_seeds(run):
    with np.load(run / "dataset.npz") as data:
        n = len(data["action"])
        assert data["obs"].shape == (n, 3, 11, 11) and data["target"].shape == (n, 5)
        assert np.allclose(data["target"].sum(axis=1), 1.0)
        assert np.all(data["legal"][np.arange(n), data["action"]])
        assert np.all((data["value"] >= 0) & (data["value"] <= 1.0))
        # the last row of each scenario belongs to an agent arriving in that step (pibt solves these)
        last = np.r_[np.flatnonzero(np.diff(data["scenario_seed"])), n - 1]
        assert np.allclose(data["value"][last], 1.0)
        assert data["scenario_seed"].min() >= imitate.SEED_START


def test_arrival_values_are_each_agents_own_discounted_arrival():
    arrival = np.array([3, -1, 0])  # agent 0 arrives in step 3, agent 1 never, agent 2 in step 0
    agent = np.array([0, 0, 1, 2, 0])
    step = np.array([0, 3, 0, 0, 2])
    got = arrival_values(arrival, agent, step, 0.9)
    assert np.allclose(got, [0.9**3, 1.0, 0.0, 1.0, 0.9])


def test_resume_continues_epochs(run, tmp_path):
    out = tmp_path / "resumed"
    out.mkdir()
    for name in ("dataset.npz", "log.csv"):
        (out / name).write_bytes((run / name).read_bytes())
    src = run / "epoch_0002"
    (out / "epoch_0002").mkdir()
    for f in src.iterdir():
        (out / "epoch_0002" / f.name).write_bytes(f.read_bytes())
    assert imitate.main(["--out", str(out), "--resume", "--epochs", "1", *TINY]) == 0
    assert [int(r["epoch"]) for r in read_log(out)] == [1, 2, 3]
    assert json.loads((out / "epoch_0003" / "model.json").read_text())["extra"]["epoch"] == 3
    load_checkpoint(out / "epoch_0003")


@pytest.mark.parametrize(
    "flags",
    [
        ["--epochs", "0"],
        ["--seed-start", "1999"],
        ["--expert", "astar"],
        ["--min-size", "12", "--max-size", "10"],
        ["--resume"],
        ["--lr", "nan"],
        ["--lr", "inf"],
        ["--value-weight", "nan"],
        ["--value-weight", "-1"],
        ["--gamma", "nan"],
        ["--min-density", "nan"],
        ["--labmaze-fraction", "1.5"],
        ["--min-size", "1", "--max-size", "1"],
        ["--min-density", "0.9", "--max-density", "0.95", "--scenarios", "2", "--quiet"],
    ],
)
def test_bad_flags_one_line_exit_2(flags, tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        imitate.main(["--out", str(tmp_path / "none"), *flags])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err


def test_seeds_never_overlap_suites():
    for seed in (0, 99, 1999):
        with pytest.raises(imitate.UsageError):
            imitate.check_seeds_clear_of_suites([seed])
    args = imitate.build_parser().parse(["--out", "x", "--scenarios", "50"])
    specs = imitate.training_scenarios(args).specs()
    assert min(s.seed for s in specs) == imitate.SEED_START
    assert all(8 <= s.size <= 20 and 0.1 <= s.density <= 0.35 and 1 <= s.num_agents <= 16 for s in specs)
    imitate.check_seeds_clear_of_suites(s.seed for s in specs)


@pytest.mark.parametrize(
    "command", [[sys.executable, "-m", "train.imitate", "--help"], [sys.executable, "train/imitate.py", "--help"]]
)
def test_help_both_ways(command):
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "--resume" in done.stdout


def test_mazes_held_out_scenarios_and_a_smaller_net(tmp_path):
    out = tmp_path / "mazes"
    argv = [
        "--out",
        str(out),
        "--epochs",
        "2",
        *TINY,
        "--labmaze-fraction",
        "1",
        "--val-scenarios",
        "2",
        "--conv-channels",
        "8",
        "16",
        "--hidden",
        "32",
    ]
    assert imitate.main(argv) == 0
    rows = read_log(out)
    assert all(0.0 <= float(r["val_accuracy"]) <= 1.0 and float(r["val_loss"]) > 0 for r in rows)
    with np.load(out / "dataset.npz") as train_data, np.load(out / "dataset-val.npz") as val_data:
        meta = json.loads(str(train_data["meta"]))
        assert {spec["kind"] for spec in meta["specs"]} == {"labmaze"}
        assert not set(train_data["scenario_seed"]) & set(val_data["scenario_seed"])
        assert val_data["scenario_seed"].min() == imitate.SEED_START + 3
    net = load_checkpoint(out / "epoch_0002")
    assert net.config.conv_channels == (8, 16) and net.config.hidden == 32
    assert read_log(tmp_path / "mazes")[0]["val_loss"] != ""


def test_workers_give_the_same_dataset_and_a_network_expert_plays(tmp_path):
    """--workers 2 writes the rows --workers 1 writes; nn_prior_mamcts (the shipped net) can be the expert."""
    mcts = ["--expert", "mcts", "--mcts-preset", "nn_prior_mamcts", "--mcts-iterations", "20", "--epochs", "1"]
    datasets = []
    for workers in ("1", "2"):
        out = tmp_path / f"w{workers}"
        assert imitate.main(["--out", str(out), *TINY, *mcts, "--workers", workers]) == 0
        with np.load(out / "dataset.npz") as data:
            datasets.append({key: data[key] for key in data.files})
    one, two = datasets
    assert one.keys() == two.keys() and all(np.array_equal(one[key], two[key]) for key in one)
    meta = json.loads(str(one["meta"]))
    assert meta["mcts_preset"] == "nn_prior_mamcts" and meta["mcts_iterations"] == 20
    assert not np.all(one["target"].max(axis=1) == 1.0)  # soft targets: the tree's root visits


@pytest.mark.parametrize(
    "flags,message",
    [
        (["--mcts-preset", "fastest"], "--mcts-preset must be one of"),
        (["--mcts-checkpoint", "x"], "--mcts-checkpoint needs a network"),
        (
            ["--mcts-preset", "nn_prior_mamcts", "--mcts-checkpoint", "/absent", "--workers", "2"],
            "checkpoint /absent is not a directory",
        ),
        (["--roll-in", "learned:foo=1", "--workers", "2"], "'learned:foo=1'"),
    ],
)
def test_bad_expert_flags_are_refused_before_any_play(flags, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        imitate.main(["--out", str(tmp_path / "none"), "--expert", "mcts", *flags])
    assert info.value.code == 2 and message in capsys.readouterr().err


def test_a_roll_in_policy_moves_while_the_expert_labels(tmp_path):
    """--roll-in: the states come from the roll-in's episode (here the shipped net alone, which plays worse
    than PIBT), the action labels from the expert (PIBT), so the labels differ from the roll-in's moves."""
    runs = {}
    for flags in ([], ["--roll-in", "learned"]):
        out = tmp_path / ("dagger" if flags else "plain")
        assert imitate.main(["--out", str(out), *TINY, "--epochs", "1", *flags]) == 0
        with np.load(out / "dataset.npz") as data:
            runs[bool(flags)] = {key: data[key] for key in data.files}
    plain, dagger = runs[False], runs[True]
    assert json.loads(str(dagger["meta"]))["roll_in"] == "learned"
    assert len(plain["action"]) != len(dagger["action"]) or not np.array_equal(plain["obs"], dagger["obs"])
    assert np.all(dagger["legal"][np.arange(len(dagger["action"])), dagger["action"]])


def test_an_unknown_roll_in_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        imitate.main(["--out", str(tmp_path / "none"), "--roll-in", "teleport"])
    assert info.value.code == 2 and "--roll-in: unknown algorithm 'teleport'" in capsys.readouterr().err


def copy_dataset(src: Path, dst: Path, **meta_changes) -> Path:
    """`src` saved again at `dst` with its metadata changed (a stand-in for a dataset built another way)."""
    with np.load(src) as npz:
        arrays = {k: npz[k] for k in npz.files if k != "meta"}
        meta = {**json.loads(str(npz["meta"])), **meta_changes}
    np.savez_compressed(dst, meta=np.array(json.dumps(meta)), **arrays)
    return dst


def test_add_dataset_trains_on_all_rows(run, tmp_path):
    other = copy_dataset(run / "dataset.npz", tmp_path / "other.npz", roll_in="pibt")
    out = tmp_path / "aggregated"
    assert (
        imitate.main(
            [
                "--out",
                str(out),
                "--dataset",
                str(run / "dataset.npz"),
                "--add-dataset",
                str(other),
                "--epochs",
                "1",
                *TINY,
            ]
        )
        == 0
    )
    extra = json.loads((out / "epoch_0001" / "model.json").read_text())["extra"]
    single = json.loads((run / "epoch_0002" / "model.json").read_text())["extra"]["dataset_size"]
    assert extra["dataset_size"] == 2 * single and extra["added_datasets"] == [str(other)]


def test_a_dataset_built_with_other_flags_is_refused_unless_reused(run, tmp_path, capsys):
    out = tmp_path / "other"
    out.mkdir()
    shutil.copy(run / "dataset.npz", out / "dataset.npz")
    with pytest.raises(SystemExit) as info:
        imitate.main(["--out", str(out), "--epochs", "1", "--expert", "lacam", *TINY])
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1
    assert "was built with other flags (expert: 'pibt' there, 'lacam' here)" in err and "--reuse-dataset" in err
    with pytest.raises(SystemExit):
        imitate.main(["--out", str(out), "--epochs", "1", *TINY[:1], "4", *TINY[2:]])  # other scenarios
    assert "scenarios: 3 there, 4 here" in capsys.readouterr().err
    assert imitate.main(["--out", str(out), "--epochs", "1", "--expert", "lacam", "--reuse-dataset", *TINY]) == 0
    assert "warning:" in capsys.readouterr().err
    assert (
        imitate.main(["--out", str(tmp_path / "same"), "--dataset", str(run / "dataset.npz"), "--epochs", "1", *TINY])
        == 0
    )


@pytest.mark.parametrize("case", ["missing", "twice", "gamma", "not-npz"])
def test_add_dataset_refuses_bad_files(case, run, tmp_path, capsys):
    base = run / "dataset.npz"
    added = {
        "missing": [str(tmp_path / "none.npz")],
        "twice": [str(base)],
        "gamma": [str(copy_dataset(base, tmp_path / "g.npz", gamma=0.8))],
        "not-npz": [str(ROOT / "README.md")],
    }[case]
    flags = [f for path in added for f in ("--add-dataset", path)]
    with pytest.raises(SystemExit) as info:
        imitate.main(["--out", str(tmp_path / "out"), "--dataset", str(base), *flags, *TINY])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert (
        err.count("\n") == 1
        and {
            "missing": "does not exist",
            "twice": "named twice",
            "gamma": "gamma",
            "not-npz": "is not an imitation dataset (.npz)",
        }[case]
        in err
    )


def test_a_non_finite_loss_stops_training_in_one_line_and_keeps_the_checkpoints(tmp_path, capsys, monkeypatch):
    import train.supervised as supervised

    out = tmp_path / "run"
    flags = ["--out", str(out), "--scenarios", "3", "--max-size", "10", "--threads", "1", "--quiet"]
    assert imitate.main([*flags, "--epochs", "1"]) == 0
    first = (out / "epoch_0001" / "model.pt").read_bytes()
    real = supervised.batch_losses

    def diverged(*args, **kwargs):  # as a diverging run would: the loss turns nan
        loss, *rest = real(*args, **kwargs)
        return (loss * float("nan"), *rest)

    monkeypatch.setattr(supervised, "batch_losses", diverged)
    assert imitate.main([*flags, "--epochs", "2", "--resume"]) == 1
    err = capsys.readouterr().err
    assert "the loss became nan" in err and "training stopped" in err and "Traceback" not in err
    assert (out / "epoch_0001" / "model.pt").read_bytes() == first and not (out / "epoch_0002").exists()


def test_lacam_labels_a_dataset(tmp_path):
    """--expert lacam: policies.LaCAMPolicy plays and labels; its labels are legal moves and the meta says so."""
    from envs.settings import EnvSettings
    from policies import LaCAMPolicy
    from train.experts import ExpertConfig

    assert isinstance(ExpertConfig(expert="lacam").make_expert(EnvSettings()), LaCAMPolicy)
    out = tmp_path / "lacam"
    assert imitate.main(["--out", str(out), *TINY, "--epochs", "1", "--expert", "lacam", "--collision", "soft"]) == 0
    with np.load(out / "dataset.npz") as data:
        assert json.loads(str(data["meta"]))["expert"] == "lacam"
        assert np.all(data["legal"][np.arange(len(data["action"])), data["action"]])
        assert (data["value"] > 0).mean() > 0.9  # LaCAM brings (nearly) every agent home


# --- interruption and resume ------------------------------------------------------------------------


def _weights(folder):
    import torch

    return {k: v.clone() for k, v in torch.load(folder / "model.pt", weights_only=True).items()}


def _same(a, b):
    import torch

    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("every", [1, 3])
def test_ctrl_c_mid_epoch_saves_only_finished_epochs_and_resumes_to_the_same_weights(tmp_path, monkeypatch, every):
    import train.imitate as imitate_module
    from train import supervised

    base = [*TINY, "--threads", "1", "--checkpoint-every", str(every)]
    clean = tmp_path / "clean"  # uninterrupted, a checkpoint after every epoch (the weights do not depend on it)
    assert imitate.main(["--out", str(clean), *TINY, "--threads", "1", "--checkpoint-every", "1", "--epochs", "4"]) == 0
    real, calls = supervised.train_epoch, []

    def interrupted_in_epoch_3(net, optimizer, tensors, **kw):
        calls.append(1)
        if len(calls) == 3:  # one minibatch into epoch 3, as a Ctrl-C would land
            real(net, optimizer, {k: v[: kw["batch_size"]] for k, v in tensors.items()}, **kw)
            raise KeyboardInterrupt
        return real(net, optimizer, tensors, **kw)

    out = tmp_path / "cut"
    monkeypatch.setattr(imitate_module, "train_epoch", interrupted_in_epoch_3)
    assert imitate.main(["--out", str(out), *base, "--epochs", "4"]) == 130
    monkeypatch.setattr(imitate_module, "train_epoch", real)
    expected = ["epoch_0002"] if every == 3 else ["epoch_0001", "epoch_0002"]  # every 3: the unsaved epoch 2
    assert sorted(p.name for p in out.glob("epoch_*")) == expected
    assert _same(_weights(out / "epoch_0002"), _weights(clean / "epoch_0002"))
    assert imitate.main(["--out", str(out), *base, "--epochs", "2", "--resume"]) == 0
    assert _same(_weights(out / "epoch_0004"), _weights(clean / "epoch_0004"))
    assert [r.split(",")[0] for r in (out / "log.csv").read_text().splitlines()[1:]] == ["1", "2", "3", "4"]


def test_resume_drops_log_rows_its_checkpoints_do_not_hold_and_passes_over_a_corrupt_newest(tmp_path, capsys):
    out = tmp_path / "run"
    base = ["--out", str(out), *TINY, "--threads", "1", "--checkpoint-every", "1"]
    assert imitate.main([*base, "--epochs", "2"]) == 0
    with open(out / "log.csv", "a") as log:  # killed after logging epoch 3, before its checkpoint
        log.write("3" + ",0" * 9 + "\n")
    (out / "epoch_0002" / "model.pt").write_bytes(b"garbage")  # and a corrupt newest checkpoint
    assert imitate.main([*base, "--epochs", "1", "--resume"]) == 0
    err = capsys.readouterr().err
    assert "warning: passing over" in err and "epoch_0002" in err and "Traceback" not in err
    rows = [r.split(",")[0] for r in (out / "log.csv").read_text().splitlines()[1:]]
    assert rows == ["1", "2"]  # resumed from epoch 1: its epoch 2 replaces both stale rows
    assert (out / "epoch_0002" / "model.pt").read_bytes() != b"garbage"


def _forged_npz(path: Path, declared: tuple[int, ...]) -> Path:
    """An .npz whose obs.npy header declares a `declared` float32 array over 16 bytes of data."""
    import io
    import zipfile

    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f4", "fortran_order": False, "shape": declared})
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("obs.npy", header.getvalue() + bytes(16))
    return path


def test_a_dataset_is_bounded_before_numpy_reads_it(run, tmp_path, monkeypatch, capsys):
    """A dataset whose entries unpack past MAX_DATASET_BYTES, or whose .npy header declares an array larger than
    its entry (numpy would allocate it first), is one line, exit 2; within the bound it loads as before."""
    from train import data

    base = ["--out", str(tmp_path / "out"), "--dataset", str(run / "dataset.npz"), "--epochs", "1", *TINY]
    cases = [
        ([], "MAX_DATASET_BYTES", 1000, "more than it can need"),
        (["--add-dataset", str(_forged_npz(tmp_path / "huge.npz", (10**12,)))], None, 0, "declares a (1000000000000,)"),
        (["--add-dataset", str(_forged_npz(tmp_path / "five.npz", (5,)))], None, 0, "declares a (5,)"),
    ]
    for flags, name, value, message in cases:
        with monkeypatch.context() as patch:
            if name is not None:
                patch.setattr(data, name, value)
            with pytest.raises(SystemExit) as info:
                imitate.main([*base, *flags])
        err = capsys.readouterr().err
        assert info.value.code == 2 and err.count("\n") == 1 and message in err, err
    assert imitate.main(base) == 0  # the real dataset is well within the bound


def test_a_net_too_large_for_netconfig_is_refused_before_any_dataset(tmp_path, capsys):
    out = tmp_path / "out"
    flags = ["--radius", "32", "--hidden", "4096", "--conv-channels", "4096", "4096", *TINY]
    with pytest.raises(SystemExit) as info:
        imitate.main(["--out", str(out), *flags])
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1 and "MAX_PARAMETERS" in err and not out.exists()
