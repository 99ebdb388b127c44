"""The on-disk observation-action pairs of the decentralized policy: a folder of shards that training streams.

    DIR/card.json               what the data is (teacher, rules, generators, seeds: the writer's own dict)
    DIR/shard_00000/            one shard: rows of (features, action, value) of whole episodes
        spatial.npy             uint8 (N, CHANNELS, S, S)  policies.local_features' spatial features
        scalars.npy             int16 (N, NUM_SCALARS)      its scalar features
        action.npy              int8  (N,)                  the teacher's action, 0..4
        value.npy               float32 (N,)                the agent's discounted arrival of its current goal
        origin.npy              int32 (N, 3)                (episode, step, agent) of each row
        meta.json               {"rows": N, "radius": r, ...}

A shard is written to a temporary folder and renamed into place, so a shard is either whole or absent: an
interrupted writer resumes by writing the shards that are missing (`missing_shards`). Shard k holds the
episodes the writer derives from k alone, so the finished folder does not depend on interruptions or on how many
processes wrote it.

`ShardSet(DIR).batches(batch_size, seed, epoch)` streams minibatches: the shards in an order drawn from
(seed, epoch), `buffer` shards at a time read together and shuffled, so memory holds `buffer` shards, not the
data set. The order is a function of (seed, epoch) alone, and `skip` batches can be passed over without reading
them, so a resumed training run sees the batches an uninterrupted one would.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from policies.local_features import CHANNELS, NUM_SCALARS
from train.common import UsageError

FORMAT = "mapf-hybrid local pairs v1"
SHARD_KEYS = ("spatial", "scalars", "action", "value", "origin")
_DTYPES = {"spatial": np.uint8, "scalars": np.int16, "action": np.int8, "value": np.float32, "origin": np.int32}


def shard_name(index: int) -> str:
    return f"shard_{index:05d}"


def _shapes(rows: int, radius: int) -> dict[str, tuple[int, ...]]:
    size = 2 * radius + 1
    return {
        "spatial": (rows, CHANNELS, size, size),
        "scalars": (rows, NUM_SCALARS),
        "action": (rows,),
        "value": (rows,),
        "origin": (rows, 3),
    }


def write_card(folder: Path, card: Mapping[str, Any]) -> None:
    """Write DIR/card.json, or check that the folder's card is this one (a resumed writer must write the same
    data): a `UsageError` naming the first field that differs."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "card.json"
    wanted = {"format": FORMAT, **card}
    if path.exists():
        held = json.loads(path.read_text())
        for key in sorted(set(held) | set(wanted)):
            if held.get(key) != wanted.get(key):
                raise UsageError(
                    f"{folder} holds another data set ({key}: {held.get(key)!r} there, {wanted.get(key)!r} asked): "
                    f"use another --out, or the same settings to resume"
                )
        return
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(wanted, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, path)


def read_card(folder: Path) -> dict[str, Any]:
    path = Path(folder) / "card.json"
    if not path.is_file():
        raise UsageError(f"{folder} is not a data set of local pairs (no card.json): make one with train.local_data")
    card = json.loads(path.read_text())
    if card.get("format") != FORMAT:
        raise UsageError(f"{path} is {card.get('format')!r}, not {FORMAT!r}")
    return card


def write_shard(folder: Path, index: int, rows: Mapping[str, np.ndarray], radius: int, meta: Mapping[str, Any]) -> Path:
    """Write shard `index` of `rows` (one array per `SHARD_KEYS`, checked) atomically; returns its folder."""
    n = len(rows["action"])
    shapes = _shapes(n, radius)
    for key in SHARD_KEYS:
        array = np.asarray(rows[key])
        if array.shape != shapes[key] or array.dtype != _DTYPES[key]:
            raise ValueError(
                f"shard {key} must be {np.dtype(_DTYPES[key])} {shapes[key]}, got {array.dtype} {array.shape}"
            )
    final = Path(folder) / shard_name(index)
    tmp = Path(folder) / f".{shard_name(index)}.tmp{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for key in SHARD_KEYS:
        np.save(tmp / f"{key}.npy", np.ascontiguousarray(rows[key]), allow_pickle=False)
    (tmp / "meta.json").write_text(json.dumps({"rows": n, "radius": radius, **meta}, sort_keys=True) + "\n")
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    return final


def finished_shards(folder: Path) -> list[int]:
    """The indices of the whole shards in `folder` (a shard being written is not one)."""
    out = []
    for path in Path(folder).glob("shard_*"):
        if path.is_dir() and (path / "meta.json").is_file() and path.name[6:].isdigit():
            out.append(int(path.name[6:]))
    return sorted(out)


def missing_shards(folder: Path, count: int) -> list[int]:
    """The shard indices in 0..count-1 not yet written."""
    done = set(finished_shards(folder))
    return [k for k in range(count) if k not in done]


@dataclass(frozen=True)
class Batch:
    """One minibatch of rows."""

    spatial: np.ndarray
    scalars: np.ndarray
    action: np.ndarray
    value: np.ndarray

    def __len__(self) -> int:
        return len(self.action)


class ShardSet:
    """The whole shards of a data set folder (or the subset `indices` of them), memory-mapped and checked."""

    def __init__(self, folder: Path | str, indices: list[int] | None = None):
        self.folder = Path(folder)
        self.card = read_card(self.folder)
        have = finished_shards(self.folder)
        chosen = have if indices is None else [k for k in indices if k in set(have)]
        if not chosen:
            raise UsageError(f"{self.folder} holds none of the shards asked for (it has {len(have)})")
        self.indices = chosen
        self.rows: list[int] = []
        self.radius = -1
        for k in chosen:
            meta = json.loads((self.folder / shard_name(k) / "meta.json").read_text())
            radius = int(meta["radius"])
            if self.radius not in (-1, radius):
                raise UsageError(f"{self.folder}: shard {k} has obs radius {radius}, the others {self.radius}")
            self.radius = radius
            self.rows.append(int(meta["rows"]))

    def __len__(self) -> int:
        return int(sum(self.rows))

    def load(self, position: int) -> dict[str, np.ndarray]:
        """The arrays of the shard at `position` in `indices`, memory-mapped, each checked against its meta."""
        k, n = self.indices[position], self.rows[position]
        path = self.folder / shard_name(k)
        shapes = _shapes(n, self.radius)
        out = {}
        for key in SHARD_KEYS:
            array = np.load(path / f"{key}.npy", mmap_mode="r", allow_pickle=False)
            if array.shape != shapes[key] or array.dtype != _DTYPES[key]:
                raise UsageError(f"{path / key}.npy is {array.dtype} {array.shape}, its meta says {shapes[key]}")
            out[key] = array
        return out

    def batches(self, batch_size: int, seed: int, epoch: int, buffer: int = 4, skip: int = 0) -> Iterator[Batch]:
        """The epoch's minibatches (the last of each buffer may be short), shuffled from (seed, epoch); the first
        `skip` are passed over without being read."""
        rng = np.random.default_rng([seed, epoch])
        order = rng.permutation(len(self.indices))
        for start in range(0, len(order), buffer):
            group = order[start : start + buffer].tolist()
            total = sum(self.rows[p] for p in group)
            perm = rng.permutation(total)  # drawn even when skipped: the order does not depend on skip
            count = -(-total // batch_size)
            if skip >= count:
                skip -= count
                continue
            arrays = [self.load(p) for p in group]
            joined = {
                key: np.concatenate([a[key] for a in arrays]) for key in ("spatial", "scalars", "action", "value")
            }
            for b in range(skip, count):
                pick = perm[b * batch_size : (b + 1) * batch_size]
                yield Batch(*(joined[key][pick] for key in ("spatial", "scalars", "action", "value")))
            skip = 0
