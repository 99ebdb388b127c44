"""train.search_loop: a tiny 2-round run logs, checkpoints, keeps valid targets off the suites' seeds, learns,
and resumes (also after Ctrl-C) to the very weights of an uninterrupted run."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from policies.network import PolicyValueNet, load_checkpoint  # noqa: E402
from train import common, search_loop, supervised  # noqa: E402
from train.data import load_dataset  # noqa: E402
from train.run import EXIT_INTERRUPTED, OPTIMIZER_FILE  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TINY = [
    "--rounds",
    "2",
    "--scenarios",
    "2",
    "--iterations",
    "10",
    "--min-size",
    "8",
    "--max-size",
    "8",
    "--min-agents",
    "4",
    "--max-agents",
    "4",
    "--max-steps",
    "24",
    "--epochs",
    "1",
    "--batch-size",
    "64",
    "--radius",
    "3",
    "--quiet",
]


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("loop")
    assert search_loop.main(["--out", str(out), *TINY]) == 0
    return out


def read_log(out: Path) -> list[dict]:
    with open(out / "log.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def same_weights(a: Path, b: Path) -> bool:
    wa, wb = load_checkpoint(a).state_dict(), load_checkpoint(b).state_dict()
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def copy_round(src: Path, dst: Path, r: int) -> None:
    """dst holds src's log row and round directory of round r (as if the run had stopped after it)."""
    shutil.copytree(search_loop.round_dir(src, r), search_loop.round_dir(dst, r))
    lines = (src / "log.csv").read_text().splitlines(keepends=True)
    (dst / "log.csv").write_text("".join(lines[: r + 1]))


def test_log_has_a_row_per_round(run):
    with open(run / "log.csv", newline="") as handle:
        assert tuple(next(csv.reader(handle))) == search_loop.CSV_COLUMNS
    rows = read_log(run)
    assert [int(r["round"]) for r in rows] == [1, 2]
    for r in rows:
        assert int(r["samples"]) > 0 and 0.0 <= float(r["isr"]) <= 1.0 and float(r["csr"]) in (0.0, 1.0, 0.5)
        assert 0 < float(r["episode_length"]) <= 24 and 0.0 <= float(r["accuracy"]) <= 1.0
        assert float(r["loss"]) > 0 and float(r["play_seconds"]) > 0
    assert int(rows[1]["train_samples"]) == int(rows[0]["samples"]) + int(rows[1]["samples"])  # window 2
    assert any((run / "tb").iterdir())


def test_round_checkpoints_load_with_metadata(run):
    for r in (1, 2):
        path = search_loop.round_dir(run, r)
        net = load_checkpoint(path)
        assert net.config.obs_radius == 3
        extra = json.loads((path / "model.json").read_text())["extra"]
        assert extra["round"] == r and extra["samples"] > 0 and "command" in extra
        assert extra["expert"]["preset"] == "guided_mamcts" and 0.0 <= extra["expert"]["isr"] <= 1.0
        first = search_loop.SEED_START + (r - 1) * 2
        assert extra["scenario_seeds"] == [first, first + 1]
        assert (path / OPTIMIZER_FILE).is_file()


def test_datasets_hold_valid_targets_and_fresh_seeds(run):
    seen = set()
    for r in (1, 2):
        with np.load(search_loop.round_dir(run, r) / search_loop.DATASET_FILE) as data:
            n = len(data["action"])
            assert data["obs"].shape == (n, 3, 7, 7) and data["target"].shape == (n, 5)
            assert np.allclose(data["target"].sum(axis=1), 1.0, atol=1e-5) and np.all(data["target"] >= 0)
            assert np.all(data["legal"][np.arange(n), data["action"]])
            assert not np.any(data["target"][~data["legal"]] > 0)  # no visit mass on illegal moves
            assert np.all((data["value"] >= 0) & (data["value"] <= 1.0))
            seeds = set(np.unique(data["scenario_seed"]).tolist())
        common.check_seeds_clear_of_suites(seeds)
        assert not seeds & seen  # fresh every round
        seen |= seeds


def test_training_lowers_the_loss_on_a_fixed_dataset(run):
    data, _ = load_dataset(search_loop.round_dir(run, 1) / search_loop.DATASET_FILE, radius=3)
    tensors = supervised.to_tensors(data)
    net = load_checkpoint(search_loop.round_dir(run, 1))
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    before = supervised.evaluate_losses(net, tensors, value_weight=1.0)[0]
    for epoch in range(5):
        supervised.train_epoch(
            net, optimizer, tensors, batch_size=64, value_weight=1.0, generator=torch.Generator().manual_seed(epoch)
        )
    assert supervised.evaluate_losses(net, tensors, value_weight=1.0)[0] < before


def test_resume_after_round_1_gives_the_same_round_2(run, tmp_path):
    out = tmp_path / "resumed"
    out.mkdir()
    copy_round(run, out, 1)
    assert search_loop.main(["--out", str(out), "--resume", *TINY]) == 0
    assert [int(r["round"]) for r in read_log(out)] == [1, 2]
    assert same_weights(search_loop.round_dir(out, 2), search_loop.round_dir(run, 2))
    with (
        np.load(search_loop.round_dir(out, 2) / "dataset.npz") as a,
        np.load(search_loop.round_dir(run, 2) / "dataset.npz") as b,
    ):
        assert all(np.array_equal(a[k], b[k]) for k in ("obs", "target", "value", "scenario_seed"))


def test_ctrl_c_in_training_exits_130_and_resume_redoes_it(run, tmp_path, monkeypatch):
    out = tmp_path / "interrupted"
    out.mkdir()
    copy_round(run, out, 1)
    real = search_loop.train_epoch

    def interrupt(*args, **kwargs):
        real(*args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(search_loop, "train_epoch", interrupt)
    assert search_loop.main(["--out", str(out), "--resume", *TINY]) == EXIT_INTERRUPTED
    assert (search_loop.round_dir(out, 2) / "interrupted" / "model.pt").is_file()
    assert search_loop.completed_rounds(out) == [1]
    monkeypatch.setattr(search_loop, "train_epoch", real)
    monkeypatch.setattr(search_loop, "play_round", None)  # the saved round-2 dataset must be reused
    assert search_loop.main(["--out", str(out), "--resume", *TINY]) == 0
    assert same_weights(search_loop.round_dir(out, 2), search_loop.round_dir(run, 2))
    assert not (search_loop.round_dir(out, 2) / "interrupted").exists()


def test_init_checkpoint_is_round_0(tmp_path):
    from policies.network import NetConfig, save_checkpoint

    init = save_checkpoint(tmp_path / "init", PolicyValueNet(NetConfig(obs_radius=2), seed=7))
    flags = list(TINY)
    flags[flags.index("--rounds") + 1] = "1"
    assert search_loop.main(["--out", str(tmp_path / "o"), "--init", str(init), *flags]) == 0
    assert load_checkpoint(search_loop.round_dir(tmp_path / "o", 1)).config.obs_radius == 2  # not --radius 3


@pytest.mark.parametrize(
    "flags",
    [
        ["--rounds", "0"],
        ["--window", "0"],
        ["--seed-start", "1999"],
        ["--preset", "mamcts"],
        ["--iterations", "-1"],
        ["--init", "/nonexistent"],
        ["--resume"],
        ["--min-agents", "5", "--max-agents", "4"],
    ],
)
def test_bad_flags_one_line_exit_2(flags, tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        search_loop.main(["--out", str(tmp_path / "none"), *flags])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err


def test_resume_refuses_changed_seed_flags(run, tmp_path, capsys):
    out = tmp_path / "changed"
    out.mkdir()
    copy_round(run, out, 1)
    flags = list(TINY)
    flags[flags.index("--scenarios") + 1] = "3"
    with pytest.raises(SystemExit) as info:
        search_loop.main(["--out", str(out), "--resume", *flags])
    assert info.value.code == 2 and "--scenarios" in capsys.readouterr().err


def test_round_seeds_never_repeat_and_stay_clear():
    args = search_loop.build_parser().parse(["--out", "x", "--scenarios", "5", "--rounds", "4"])
    seeds = [s.seed for r in range(1, 5) for s in search_loop.round_plan(args, radius=5).specs(r)]
    assert len(set(seeds)) == 20 and min(seeds) == search_loop.SEED_START
    with pytest.raises(common.UsageError):
        search_loop.check_args(search_loop.build_parser().parse(["--out", "x", "--seed-start", "0"]))


@pytest.mark.parametrize(
    "command",
    [[sys.executable, "-m", "train.search_loop", "--help"], [sys.executable, "train/search_loop.py", "--help"]],
)
def test_help_both_ways(command):
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "--resume" in done.stdout and "--window" in done.stdout


def test_ctrl_c_in_round_1_resumes_from_round_0(run, tmp_path, monkeypatch):
    out = tmp_path / "first"
    real = search_loop.train_epoch

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(search_loop, "train_epoch", interrupt)
    assert search_loop.main(["--out", str(out), *TINY]) == EXIT_INTERRUPTED
    assert search_loop.completed_rounds(out) == [] and (out / "round_01" / "dataset.npz").is_file()
    monkeypatch.setattr(search_loop, "train_epoch", real)
    flags = list(TINY)
    flags[flags.index("--rounds") + 1] = "1"
    assert search_loop.main(["--out", str(out), "--resume", *flags]) == 0
    assert same_weights(search_loop.round_dir(out, 1), search_loop.round_dir(run, 1))


@pytest.mark.parametrize(
    "body, message",
    [
        ("{not json", "is not valid JSON"),
        ("[1, 2]", "has no 'config' entry"),
        ('{"config": {}, "extra": {"flags": 3}}', "records no train.search_loop flags"),
        ("[" * 100_000, "is not valid JSON"),  # too deep for json: a RecursionError
        (" " * (5 * 2**20), "more than a model.json can"),  # read by policies.network's bounded reader
    ],
)
def test_a_damaged_round_model_json_on_resume_is_one_line(run, tmp_path, capsys, body, message):
    out = tmp_path / "damaged"
    out.mkdir()
    copy_round(run, out, 1)
    (search_loop.round_dir(out, 1) / "model.json").write_text(body)
    with pytest.raises(SystemExit) as info:
        search_loop.main(["--out", str(out), "--resume", *TINY])
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1 and message in err, err
