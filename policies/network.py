"""`PolicyValueNet`: one small network shared by every agent, and its checkpoints (needs torch).

A joint state of n agents is a batch of n rows (see `policies.features`), so the same weights serve
any number of agents on any map size; only the observation radius is fixed by the architecture.

    obs (B, 3, 2r+1, 2r+1) -> conv 3x3 -> ReLU -> conv 3x3 stride 2 -> ReLU -> flatten --+
    extra (B, F) -> linear -> ReLU ---------------------------------------------------------+-> concat
      -> linear (hidden) -> ReLU -> logits (B, 5), illegal moves set to ILLEGAL_LOGIT
                                 -> value (B,)

Checkpoints are a directory holding `model.pt` (the state_dict) and `model.json` (the `NetConfig`,
the features version, the package version and any caller metadata); `load_checkpoint` refuses a
checkpoint that does not fit the code with a `CheckpointError` saying what differs, and bounds what it reads
by the architecture the metadata declares before it reads or builds anything (docs/network.md, "Bounded reads").
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import os
import struct
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import torch
from torch import nn

from envs.rules import NUM_ACTIONS
from envs.settings import PAPER_SETTINGS
from policies.features import FEATURES_VERSION, MAX_LAYER, MAX_RADIUS, NUM_EXTRA, OBS_CHANNELS

ILLEGAL_LOGIT = -1e9  # what a masked (illegal) action's logit is set to; softmax gives it probability 0
WEIGHTS_FILE, CONFIG_FILE = "model.pt", "model.json"
C = TypeVar("C")  # a config dataclass read from a checkpoint


class CheckpointError(ValueError):
    """A checkpoint is missing, malformed, or does not match the code's architecture or features."""


# MAX_LAYER (the widest layer a NetConfig may ask for) and MAX_RADIUS (the largest observation radius) live in
# policies.features, torch-free, so that the training scripts bound their flags by them without importing torch.
# The most parameters a NetConfig may describe (~128 MB of float32 weights), counted from its sizes before any
# module is built: each size within its own bound can still multiply up to ~73 GB (conv_channels=[1, 4096],
# hidden=4096, obs_radius=32). The shipped nets have 81,830; train.imitate's widest --hidden (4096) at radius 5
# with the default channels has 4.9 million.
MAX_PARAMETERS = 32_000_000
MAX_META_BYTES = 4 * 2**20  # the largest model.json read (the shipped ones are under 1 KB)
# A torch file read from a checkpoint may unpack to at most ELEMENT_BYTES per parameter it can hold (float64 at
# the widest) plus FILE_SLACK (its pickle and small records).
ELEMENT_BYTES = 8
FILE_SLACK = 2**20
MAX_DIRECTORY_BYTES = 2**20  # ... and a zip directory of at most this (a state_dict's is under 2 KB)


@dataclass(frozen=True)
class NetConfig:
    """Everything that fixes the network's shapes and the features it expects (bounded: MAX_LAYER, MAX_RADIUS and
    MAX_PARAMETERS for the whole net)."""

    obs_radius: int = PAPER_SETTINGS.obs_radius  # the env's obs_radius; the view is (2r+1) x (2r+1)
    obs_channels: int = OBS_CHANNELS
    conv_channels: tuple[int, int] = (16, 32)
    extra_features: int = NUM_EXTRA
    extra_hidden: int = 32
    hidden: int = 64
    features_version: int = FEATURES_VERSION

    def __post_init__(self) -> None:
        channels = self.conv_channels
        if not isinstance(channels, (tuple, list)) or len(channels) != 2:
            raise ValueError(f"conv_channels must hold 2 sizes, got {channels!r}")
        object.__setattr__(self, "conv_channels", tuple(channels))
        # integers only ("5" and 5.0 are refused), bounded before anything is allocated: a config read from a
        # file must not be able to ask for gigabytes (hidden=2e6 would be ~9.5 GB of weights)
        sizes = {"obs_channels": self.obs_channels, "extra_features": self.extra_features,
                 "extra_hidden": self.extra_hidden, "hidden": self.hidden,
                 "conv_channels[0]": channels[0], "conv_channels[1]": channels[1]}  # fmt: skip
        for name, value in {"obs_radius": self.obs_radius, "features_version": self.features_version, **sizes}.items():
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{name} must be an integer, got {value!r}")
        for name, value in sizes.items():
            if not 1 <= value <= MAX_LAYER:
                raise ValueError(f"{name} must be in 1..{MAX_LAYER}, got {value}")
        if not 0 <= self.obs_radius <= MAX_RADIUS:
            raise ValueError(f"obs_radius must be in 0..{MAX_RADIUS}, got {self.obs_radius}")
        if self.num_parameters() > MAX_PARAMETERS:
            raise ValueError(
                f"the network would have {self.num_parameters():,} parameters, more than "
                f"MAX_PARAMETERS ({MAX_PARAMETERS:,}): choose smaller layers or radius"
            )

    def conv_output_size(self) -> int:
        """The flattened conv output's width: conv2's channels on a (r+1) x (r+1) map (3x3, stride 2, padding 1
        halves 2r+1 cells, rounding up)."""
        return self.conv_channels[1] * (self.obs_radius + 1) ** 2

    def shapes(self) -> dict[str, tuple[int, ...]]:
        """The shape of every tensor in `PolicyValueNet(self).state_dict()`, from the sizes alone (nothing is
        built): what a checkpoint's weights are checked against before the net is made."""
        c1, c2 = self.conv_channels
        layers = {
            "conv.0": (c1, self.obs_channels, 3, 3),
            "conv.2": (c2, c1, 3, 3),
            "extra.0": (self.extra_hidden, self.extra_features),
            "joint.0": (self.hidden, self.conv_output_size() + self.extra_hidden),
            "policy_head": (NUM_ACTIONS, self.hidden),
            "value_head": (1, self.hidden),
        }
        return {
            f"{name}.{kind}": shape if kind == "weight" else shape[:1]
            for name, shape in layers.items()
            for kind in ("weight", "bias")
        }

    def num_parameters(self) -> int:
        """The parameter count of `PolicyValueNet(self)`, from `shapes` (nothing is built)."""
        return sum(math.prod(shape) for shape in self.shapes().values())

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["conv_channels"] = list(self.conv_channels)
        return data

    @classmethod
    def from_dict(cls, data: Any) -> NetConfig:
        """The config from `to_dict`'s output; a `CheckpointError` naming unknown or missing keys."""
        return config_from_dict(cls, data)


def config_from_dict(cls: type[C], data: Any) -> C:
    """A config dataclass `cls` from its `dataclasses.asdict` form read off a checkpoint's JSON; a one-line
    `CheckpointError` naming unknown or missing keys, or what the constructor refused."""
    name = cls.__name__
    if not isinstance(data, dict):
        raise CheckpointError(f"a {name} must be a JSON object, got {type(data).__name__}")
    known = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown, missing = sorted(set(data) - known), sorted(known - set(data))
    if unknown or missing:
        raise CheckpointError(f"not a {name}: unknown keys {unknown}, missing keys {missing}")
    try:
        return cls(**data)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"not a valid {name}: {exc}") from None


@contextlib.contextmanager
def torch_threads(count: int | None = 1) -> Iterator[None]:
    """Run the block's torch ops on `count` threads (None: torch's setting as it is), restoring it after.

    The net's batches are small, and a process whose torch has started its thread pool deadlocks the
    workers it forks (`mapf-hybrid eval --workers`): building, loading and running the net on one
    thread keeps the pool from starting (docs/guidance.md).
    """
    saved = torch.get_num_threads()
    if count is not None:
        torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(saved)


class PolicyValueNet(nn.Module):
    """Per-agent policy logits (illegal moves masked) and value; weights shared by all agents.

    `seed` initialises the weights from a private generator (the global torch RNG is left alone).
    """

    def __init__(self, config: NetConfig | None = None, seed: int | None = 0):
        super().__init__()
        self.config = config = config or NetConfig()
        c1, c2 = config.conv_channels
        with torch.random.fork_rng(devices=[]), torch_threads():
            if seed is not None:
                torch.manual_seed(int(seed))
            self.conv = nn.Sequential(
                nn.Conv2d(config.obs_channels, c1, 3, padding=1),
                nn.ReLU(),
                nn.Conv2d(c1, c2, 3, stride=2, padding=1),
                nn.ReLU(),
                nn.Flatten(),
            )
            flat = config.conv_output_size()  # computed, not by a dry pass: no activations of a wide net
            self.extra = nn.Sequential(nn.Linear(config.extra_features, config.extra_hidden), nn.ReLU())
            self.joint = nn.Sequential(nn.Linear(flat + config.extra_hidden, config.hidden), nn.ReLU())
            self.policy_head = nn.Linear(config.hidden, NUM_ACTIONS)
            self.value_head = nn.Linear(config.hidden, 1)

    def forward(self, obs: torch.Tensor, extra: torch.Tensor, legal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, C, H, W), extra (B, F), legal (B, 5) bool -> (masked logits (B, 5), value (B,))."""
        h = self.joint(torch.cat([self.conv(obs), self.extra(extra)], dim=1))
        logits = self.policy_head(h).masked_fill(~legal, ILLEGAL_LOGIT)
        return logits, self.value_head(h).squeeze(1)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def _package_version() -> str:
    try:
        from importlib.metadata import version

        return version("mapf-hybrid")
    except Exception:  # not installed (running from a source tree)
        return "unknown"


def save_checkpoint(path: str | Path, net: PolicyValueNet, extra_meta: dict[str, Any] | None = None) -> Path:
    """Write `path/model.pt` (state_dict) and `path/model.json` (config and metadata); returns `path`.

    Each file is written to a temporary name and moved into place, so a process killed while saving leaves a
    file missing (an incomplete checkpoint, which a resume passes over with a warning), never a truncated one.
    """
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    meta = {
        "config": net.config.to_dict(),
        "features_version": FEATURES_VERSION,
        "package_version": _package_version(),
        "extra": dict(extra_meta or {}),
    }
    state = net.state_dict()
    write_atomically(path / WEIGHTS_FILE, lambda tmp: torch.save(state, tmp))
    text = json.dumps(meta, indent=2, sort_keys=True) + "\n"
    write_atomically(path / CONFIG_FILE, lambda tmp: tmp.write_text(text))
    return path


def write_atomically(path: Path, write: Callable[[Path], object]) -> None:
    """`write(tmp)` into a temporary file beside `path`, then move it onto `path` (os.replace: all or nothing)."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def read_checkpoint_meta(path: str | Path) -> dict[str, Any]:
    """The checkpoint's JSON, checked to hold a valid config; `CheckpointError` otherwise."""
    path = Path(path)
    if not path.is_dir():
        raise CheckpointError(f"checkpoint {path} is not a directory (expected {WEIGHTS_FILE} and {CONFIG_FILE})")
    for name in (CONFIG_FILE, WEIGHTS_FILE):
        if not (path / name).is_file():
            raise CheckpointError(f"checkpoint {path} is missing {name}")
    try:
        size = (path / CONFIG_FILE).stat().st_size
        if size > MAX_META_BYTES:
            raise CheckpointError(
                f"{path / CONFIG_FILE} holds {size:,} bytes, more than a model.json can ({MAX_META_BYTES:,})"
            )
        meta = json.loads((path / CONFIG_FILE).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise CheckpointError(f"{path / CONFIG_FILE} is not valid JSON: {_first_line(exc)}") from None
    if not isinstance(meta, dict) or "config" not in meta:
        raise CheckpointError(f"{path / CONFIG_FILE} has no 'config' entry")
    return meta


def read_net_config(path: str | Path) -> NetConfig:
    """The checkpoint's `NetConfig` (bounded, MAX_PARAMETERS included) and features version, checked against
    the code's; a one-line `CheckpointError` otherwise. Nothing is built."""
    path = Path(path)
    meta = read_checkpoint_meta(path)
    config = NetConfig.from_dict(meta["config"])
    saved_version = meta.get("features_version", config.features_version)
    for where, version in (("features_version", saved_version), ("config.features_version", config.features_version)):
        if version != FEATURES_VERSION:
            raise CheckpointError(
                f"{path / CONFIG_FILE}: {where} is {version!r}, but the code's features are "
                f"version {FEATURES_VERSION} (policies.features.FEATURES_VERSION)"
            )
    return config


def tensor_bytes_limit(parameters: int) -> int:
    """The most bytes a torch file holding `parameters` numbers may unpack to (see ELEMENT_BYTES)."""
    return ELEMENT_BYTES * parameters + FILE_SLACK


_END = struct.Struct("<4s4H2LH")  # a zip's end of central directory record
_END64_LOCATOR = struct.Struct("<4sLQL")  # ... and, before it, the zip64 locator and record
_END64 = struct.Struct("<4sQ2H2L4Q")


def _central_directory_size(data: bytes) -> int | None:
    """The size in bytes of the zip's central directory as Python's zipfile finds it (the end record at the very
    end, else the last one in the final 64 KiB; the zip64 record just before it wins), or None if there is none."""
    start = len(data) - _END.size
    if not (start >= 0 and data[start : start + 4] == b"PK\x05\x06" and data[-2:] == b"\x00\x00"):
        start = data.rfind(b"PK\x05\x06", max(len(data) - 2**16 - _END.size, 0))
        if start < 0 or len(data) - start < _END.size:
            return None
    size = int(_END.unpack_from(data, start)[5])
    locator, record = start - _END64_LOCATOR.size, start - _END64_LOCATOR.size - _END64.size
    if record >= 0 and data[locator : locator + 4] == b"PK\x06\x07" and data[record : record + 4] == b"PK\x06\x06":
        size = int(_END64.unpack_from(data, record)[8])
    return size


def checked_zip(source: Path | bytes, limit: int, what: str) -> bytes:
    """The bytes of a zip file (read from `source`, a path, or given) that cannot unpack to more than `limit`
    bytes: the file's size, its central directory and every entry's declared uncompressed size, one by one and
    in total, are checked before anything is unpacked; a one-line `CheckpointError` starting with `what`
    otherwise. A zip must also start as one: torch reads a file that does not as its legacy format, which
    allocates whatever sizes its pickle declares."""
    try:
        size = source.stat().st_size if isinstance(source, Path) else len(source)
        if size > limit:
            raise CheckpointError(f"{what}: it holds {size:,} bytes, more than it can need ({limit:,})")
        data = source.read_bytes() if isinstance(source, Path) else source
        directory = _central_directory_size(data)
        if data[:4] != b"PK\x03\x04" or directory is None:
            raise CheckpointError(f"{what}: not a zip file (truncated, or never one)")
        if directory > MAX_DIRECTORY_BYTES:
            raise CheckpointError(
                f"{what}: its zip directory declares {directory:,} bytes (at most {MAX_DIRECTORY_BYTES:,})"
            )
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            entries = archive.infolist()
    except CheckpointError:
        raise
    except (OSError, zipfile.BadZipFile, EOFError, ValueError, struct.error) as exc:
        raise CheckpointError(f"{what}: {type(exc).__name__}: {_first_line(exc)}") from None
    total = 0
    for entry in entries:
        total += entry.file_size
        if total > limit:
            raise CheckpointError(
                f"{what}: its entry {entry.filename!r} unpacks to {entry.file_size:,} bytes, {total:,} with the "
                f"entries before it, more than it can need ({limit:,})"
            )
    return data


def load_tensors(source: Path | bytes, limit: int, name: str) -> Any:
    """torch.load (weights_only, on the CPU) of a torch file, `source` a path or its bytes, that `checked_zip`
    bounds by `limit` bytes first (the bytes it checked are the ones loaded); a one-line `CheckpointError`
    naming `name` for anything torch cannot read."""
    what = f"{name} is not a readable torch state_dict"
    data = checked_zip(source, limit, what)
    try:
        return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt file
        raise CheckpointError(f"{what}: {type(exc).__name__}: {_first_line(exc)}") from None


def _first_line(exc: BaseException) -> str:
    text = str(exc)
    return text.splitlines()[0][:300] if text else ""


def checked_state(weights: Path, parameters: int, expected: dict[str, tuple[int, ...]]) -> dict[str, torch.Tensor]:
    """The state_dict in `weights`, read within the bytes `parameters` allow, with exactly the `expected` keys and
    shapes (checked before any net is built: a config the weights do not fit builds nothing) and finite values;
    a one-line `CheckpointError` naming what does not fit."""
    state = load_tensors(weights, tensor_bytes_limit(parameters), str(weights))
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{weights} does not hold a state_dict of tensors")
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    if missing or unexpected:
        raise CheckpointError(
            f"{weights} does not match the architecture in {CONFIG_FILE}: "
            f"missing keys {missing}, unexpected keys {unexpected}"
        )
    for key, shape in expected.items():
        if tuple(state[key].shape) != shape:
            raise CheckpointError(
                f"{weights}: tensor {key!r} has shape {tuple(state[key].shape)}, "
                f"but the architecture in {CONFIG_FILE} needs {shape}"
            )
    with torch_threads():
        for key, tensor in state.items():
            if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
                raise CheckpointError(f"{weights}: tensor {key!r} holds nan or inf values")
    return state


def load_checkpoint(path: str | Path) -> PolicyValueNet:
    """The network saved at `path`, in eval mode; a `CheckpointError` saying what does not match.

    The config is checked (MAX_PARAMETERS included) and the weights file's sizes bounded by it before
    anything is read or built, so a small or tampered checkpoint cannot make it allocate more than its
    architecture needs."""
    path = Path(path)
    config = read_net_config(path)
    state = checked_state(path / WEIGHTS_FILE, config.num_parameters(), config.shapes())
    with torch_threads():  # one thread, as everywhere in the parent: forked workers must not inherit a pool
        net = PolicyValueNet(config, seed=None)
        net.load_state_dict(state)
    net.eval()
    return net
