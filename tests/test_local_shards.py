"""The decentralized policy's on-disk pairs (train/local_shards.py): shards round-trip, a half-written shard is not
one, a resumed writer must write the same data, and the stream of batches depends on (seed, epoch) alone."""

from __future__ import annotations

import numpy as np
import pytest

from train.common import UsageError
from train.local_shards import (
    ShardSet,
    finished_shards,
    missing_shards,
    read_card,
    shard_name,
    write_card,
    write_shard,
)

RADIUS = 2


def rows(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "spatial": rng.integers(0, 256, size=(n, 4, 5, 5)).astype(np.uint8),
        "scalars": rng.integers(-50, 50, size=(n, 3)).astype(np.int16),
        "action": rng.integers(0, 5, size=n).astype(np.int8),
        "value": rng.random(n).astype(np.float32),
        "origin": np.stack([np.full(n, seed), np.arange(n), np.zeros(n)], axis=1).astype(np.int32),
    }


def make(folder, sizes) -> list[dict[str, np.ndarray]]:
    write_card(folder, {"teacher": "test"})
    written = []
    for k, n in enumerate(sizes):
        written.append(rows(n, k))
        write_shard(folder, k, written[-1], RADIUS, {"episodes": 1})
    return written


def test_shards_round_trip(tmp_path):
    written = make(tmp_path, [7, 13, 5])
    data = ShardSet(tmp_path)
    assert len(data) == 25 and data.radius == RADIUS and read_card(tmp_path)["teacher"] == "test"
    for position, expected in enumerate(written):
        loaded = data.load(position)
        for key, array in expected.items():
            assert np.array_equal(loaded[key], array)


def test_a_half_written_shard_is_missing_and_is_rewritten(tmp_path):
    make(tmp_path, [4, 4])
    (tmp_path / f".{shard_name(2)}.tmp123").mkdir()  # a writer killed mid-shard
    (tmp_path / shard_name(3)).mkdir()  # no meta.json: never finished
    assert finished_shards(tmp_path) == [0, 1]
    assert missing_shards(tmp_path, 4) == [2, 3]
    write_shard(tmp_path, 3, rows(2, 9), RADIUS, {})
    assert missing_shards(tmp_path, 4) == [2]


def test_a_resumed_writer_must_write_the_same_data(tmp_path):
    write_card(tmp_path, {"teacher": "windowed", "pairs": 10})
    write_card(tmp_path, {"teacher": "windowed", "pairs": 10})
    with pytest.raises(UsageError, match="teacher"):
        write_card(tmp_path, {"teacher": "pibt", "pairs": 10})


def test_bad_rows_and_folders_are_refused(tmp_path):
    bad = rows(3, 0)
    bad["action"] = bad["action"].astype(np.int64)
    with pytest.raises(ValueError, match="action"):
        write_shard(tmp_path, 0, bad, RADIUS, {})
    with pytest.raises(UsageError, match="card.json"):
        ShardSet(tmp_path)


def test_batches_cover_every_row_once_and_depend_on_seed_and_epoch_only(tmp_path):
    make(tmp_path, [7, 13, 5, 9, 11])
    data = ShardSet(tmp_path)

    def stream(seed, epoch, skip=0, buffer=2):
        return [b.value for b in data.batches(4, seed=seed, epoch=epoch, buffer=buffer, skip=skip)]

    first = stream(0, 0)
    values = np.concatenate(first)
    assert len(values) == len(data) and len(np.unique(values)) == len(data)
    assert all(np.array_equal(a, b) for a, b in zip(first, stream(0, 0)))
    assert not np.array_equal(values, np.concatenate(stream(0, 1)))
    assert not np.array_equal(values, np.concatenate(stream(1, 0)))
    for skip in (1, 3, 5, len(first) - 1):
        resumed = stream(0, 0, skip=skip)
        assert len(resumed) == len(first) - skip
        assert all(np.array_equal(a, b) for a, b in zip(first[skip:], resumed))
