"""train.local_train: streaming training of the local net; a stopped or interrupted run resumes to the weights of an
uninterrupted one, bad flags exit 2 in one line, the log holds the split and the throughput."""

from __future__ import annotations

import csv
import json
import signal
from pathlib import Path

import numpy as np
import pytest
import torch

from envs.rules import MOVES
from policies.local_net import load_local
from train import local_train
from train.local_shards import write_card, write_shard

RADIUS = 2
TINY = ["--arch", "conv", "--channels", "4", "--depth", "1", "--hidden", "8", "--batch-size", "32"]


def tiny_data(folder: Path, shards: int = 7, rows: int = 90, seed: int = 0) -> Path:
    """Random rows of the contract's shapes, each teacher action legal (never onto a BLOCKED cell)."""
    write_card(folder, {"teacher": "random", "seed": seed})
    rng = np.random.default_rng(seed)
    size = 2 * RADIUS + 1
    for k in range(shards):
        spatial = rng.integers(0, 2, (rows, 4, size, size), dtype=np.uint8)
        spatial[:, 2] = rng.integers(2, 256, (rows, size, size), dtype=np.uint8)
        action = rng.integers(0, 5, rows).astype(np.int8)
        action[spatial[np.arange(rows), 0, RADIUS + MOVES[action, 0], RADIUS + MOVES[action, 1]] == 1] = 0
        rows_of = {
            "spatial": spatial,
            "scalars": rng.integers(-9, 9, (rows, 3)).astype(np.int16),
            "action": action,
            "value": rng.random(rows).astype(np.float32),
            "origin": np.zeros((rows, 3), dtype=np.int32),
        }
        write_shard(folder, k, rows_of, RADIUS, {})
    return folder


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return tiny_data(tmp_path_factory.mktemp("pairs"))


def run(data: Path, out: Path, *extra: str) -> int:
    return local_train.main(["--data", str(data), "--out", str(out), "--quiet", "--val-every", "3", *TINY, *extra])


def final_weights(out: Path) -> dict[str, torch.Tensor]:
    newest = sorted(out.glob("step_*"))[-1]
    return load_local(newest).state_dict()


def assert_same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_a_stopped_run_resumes_to_the_uninterrupted_weights(data, tmp_path):
    assert run(data, tmp_path / "whole", "--epochs", "2", "--checkpoint-every", "4") == 0
    parts = tmp_path / "parts"
    assert run(data, parts, "--epochs", "2", "--checkpoint-every", "4", "--max-batches", "5") == 0  # mid-epoch
    assert run(data, parts, "--epochs", "2", "--checkpoint-every", "4", "--max-batches", "9", "--resume") == 0
    assert run(data, parts, "--epochs", "2", "--checkpoint-every", "4", "--resume") == 0
    assert_same(final_weights(tmp_path / "whole"), final_weights(parts))
    # the resumed log holds the uninterrupted one's rows (its time boxes add a held-out score where each stopped)
    whole, pieced = (
        {r["step"]: r for r in csv.DictReader(open(out / "log.csv"))} for out in (tmp_path / "whole", parts)
    )
    assert set(whole) < set(pieced)
    assert all(whole[step]["val_loss"] == pieced[step]["val_loss"] for step in whole)


def test_ctrl_c_saves_exits_130_and_resumes_to_the_same_weights(data, tmp_path, monkeypatch):
    assert run(data, tmp_path / "whole", "--epochs", "1") == 0
    calls = {"n": 0}
    plain = local_train.losses

    def interrupting(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            signal.raise_signal(signal.SIGINT)  # Ctrl-C in the middle of a batch: that batch still finishes
        return plain(*args, **kwargs)

    monkeypatch.setattr(local_train, "losses", interrupting)
    parts = tmp_path / "parts"
    assert run(data, parts, "--epochs", "1") == 130
    saved = json.loads((sorted(parts.glob("step_*"))[-1] / "model.json").read_text())["extra"]
    assert (saved["epoch"], saved["batch"], saved["step"]) == (0, 3, 3)
    monkeypatch.setattr(local_train, "losses", plain)
    assert run(data, parts, "--epochs", "1", "--resume") == 0
    assert_same(final_weights(tmp_path / "whole"), final_weights(parts))


def test_the_log_names_the_split_and_the_throughput(data, tmp_path, capsys):
    out = tmp_path / "run"
    assert (
        local_train.main(["--data", str(data), "--out", str(out), "--val-every", "3", *TINY, "--log-every", "2"]) == 0
    )
    printed = capsys.readouterr().out
    assert "validation: shards k % 3 == 0, [0, 3, 6]" in printed and "pairs/s" in printed
    plan = json.loads((out / "plan.json").read_text())
    assert plan["val"] == [0, 3, 6] and plan["train"] == [1, 2, 4, 5]
    rows = list(csv.DictReader(open(out / "log.csv")))
    assert all(float(r["pairs_per_s"]) > 0 for r in rows if r["val_accuracy"] == "")
    assert rows[-1]["val_accuracy"] != "" and 0 <= float(rows[-1]["val_accuracy"]) <= 1
    assert list((out / "tb").iterdir())  # TensorBoard scalars


def test_max_pairs_takes_the_first_training_shards(data, tmp_path):
    assert run(data, tmp_path / "run", "--max-pairs", "100", "--max-batches", "1") == 0
    assert json.loads((tmp_path / "run" / "plan.json").read_text())["train"] == [1, 2]


def test_a_grown_data_folder_does_not_change_a_resumed_run(tmp_path):
    data = tiny_data(tmp_path / "pairs", shards=4)
    out = tmp_path / "run"
    assert run(data, out, "--max-batches", "2") == 0
    tiny_data(data, shards=7)  # the generation went on: shards 4..6 appear
    assert run(data, out, "--resume") == 0
    extra = json.loads((sorted(out.glob("step_*"))[-1] / "model.json").read_text())["extra"]
    assert extra["train_shards"] == [1, 2] and extra["val_shards"] == [0, 3]


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--lr", "0"], "--lr"),
        (["--batch-size", "0"], "--batch-size"),
        (["--arch", "rnn"], "--arch"),
        (["--val-every", "1"], "--val-every"),
        (["--epochs", "nan"], "--epochs"),
        (["--max-minutes", "-1"], "--max-minutes"),
        (["--resume"], "plan.json is missing"),
        (["--arch", "transformer", "--channels", "6", "--heads", "4"], "multiple of heads"),
    ],
)
def test_bad_flags_exit_2_in_one_line(data, tmp_path, capsys, flags, message):
    with pytest.raises(SystemExit) as caught:
        local_train.main(["--data", str(data), "--out", str(tmp_path / "run"), *flags])
    assert caught.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and message in err


def test_bad_data_folders_exit_2_in_one_line(data, tmp_path, capsys):
    cases = [tmp_path / "none", tiny_data(tmp_path / "all-held-out", shards=1)]
    for folder in cases:
        with pytest.raises(SystemExit) as caught:
            local_train.main(["--data", str(folder), "--out", str(tmp_path / "run")])
        assert caught.value.code == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert run(data, tmp_path / "run", "--max-batches", "1") == 0
    capsys.readouterr()
    for flags in (["--batch-size", "64", "--resume"], []):  # another batch size on resume; a second fresh run
        with pytest.raises(SystemExit) as caught:
            local_train.main(["--data", str(data), "--out", str(tmp_path / "run"), "--val-every", "3", *flags])
        assert caught.value.code == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
