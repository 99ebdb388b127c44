"""`PolicyValueNet`: one small network shared by every agent, and its checkpoints (needs torch).

A joint state of n agents is a batch of n rows (see `policies.features`), so the same weights serve
any number of agents on any map size; only the observation radius is fixed by the architecture.

    obs (B, 3, 2r+1, 2r+1) -> conv 3x3 -> ReLU -> conv 3x3 stride 2 -> ReLU -> flatten --+
    extra (B, F) -> linear -> ReLU ---------------------------------------------------------+-> concat
      -> linear (hidden) -> ReLU -> logits (B, 5), illegal moves set to ILLEGAL_LOGIT
                                 -> value (B,)

Checkpoints are a directory holding `model.pt` (the state_dict) and `model.json` (the `NetConfig`,
the features version, the package version and any caller metadata); `load_checkpoint` refuses a
checkpoint that does not fit the code with a `CheckpointError` saying what differs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from envs.rules import NUM_ACTIONS
from envs.settings import PAPER_SETTINGS
from policies.features import FEATURES_VERSION, NUM_EXTRA, OBS_CHANNELS

ILLEGAL_LOGIT = -1e9  # what a masked (illegal) action's logit is set to; softmax gives it probability 0
WEIGHTS_FILE, CONFIG_FILE = "model.pt", "model.json"


class CheckpointError(ValueError):
    """A checkpoint is missing, malformed, or does not match the code's architecture or features."""


MAX_LAYER = 4096  # the widest layer a NetConfig may ask for
MAX_RADIUS = 32  # the largest observation radius


@dataclass(frozen=True)
class NetConfig:
    """Everything that fixes the network's shapes and the features it expects (sizes bounded: MAX_LAYER, MAX_RADIUS)."""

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

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["conv_channels"] = list(self.conv_channels)
        return data

    @classmethod
    def from_dict(cls, data: Any) -> NetConfig:
        """The config from `to_dict`'s output; a `CheckpointError` naming unknown or missing keys."""
        if not isinstance(data, dict):
            raise CheckpointError(f"a NetConfig must be a JSON object, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown, missing = sorted(set(data) - known), sorted(known - set(data))
        if unknown or missing:
            raise CheckpointError(f"not a NetConfig: unknown keys {unknown}, missing keys {missing}")
        try:
            return cls(**data)
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f"not a valid NetConfig: {exc}") from None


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
        size = 2 * config.obs_radius + 1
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
            with torch.no_grad():  # size the flattened conv output by a dry pass
                flat = self.conv(torch.zeros(1, config.obs_channels, size, size)).shape[1]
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
    """Write `path/model.pt` (state_dict) and `path/model.json` (config and metadata); returns `path`."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    meta = {
        "config": net.config.to_dict(),
        "features_version": FEATURES_VERSION,
        "package_version": _package_version(),
        "extra": dict(extra_meta or {}),
    }
    torch.save(net.state_dict(), path / WEIGHTS_FILE)
    (path / CONFIG_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return path


def read_checkpoint_meta(path: str | Path) -> dict[str, Any]:
    """The checkpoint's JSON, checked to hold a valid config; `CheckpointError` otherwise."""
    path = Path(path)
    if not path.is_dir():
        raise CheckpointError(f"checkpoint {path} is not a directory (expected {WEIGHTS_FILE} and {CONFIG_FILE})")
    for name in (CONFIG_FILE, WEIGHTS_FILE):
        if not (path / name).is_file():
            raise CheckpointError(f"checkpoint {path} is missing {name}")
    try:
        meta = json.loads((path / CONFIG_FILE).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path / CONFIG_FILE} is not valid JSON: {exc}") from None
    if not isinstance(meta, dict) or "config" not in meta:
        raise CheckpointError(f"{path / CONFIG_FILE} has no 'config' entry")
    return meta


def load_checkpoint(path: str | Path) -> PolicyValueNet:
    """The network saved at `path`, in eval mode; a `CheckpointError` saying what does not match."""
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
    try:
        state = torch.load(path / WEIGHTS_FILE, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt file
        raise CheckpointError(
            f"{path / WEIGHTS_FILE} is not a readable torch state_dict: "
            f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        ) from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{path / WEIGHTS_FILE} does not hold a state_dict of tensors")
    with torch_threads():
        net = PolicyValueNet(config, seed=None)
    expected = net.state_dict()
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    if missing or unexpected:
        raise CheckpointError(
            f"{path / WEIGHTS_FILE} does not match the architecture in {CONFIG_FILE}: "
            f"missing keys {missing}, unexpected keys {unexpected}"
        )
    for key, tensor in expected.items():
        if tuple(state[key].shape) != tuple(tensor.shape):
            raise CheckpointError(
                f"{path / WEIGHTS_FILE}: tensor {key!r} has shape {tuple(state[key].shape)}, "
                f"but the architecture in {CONFIG_FILE} needs {tuple(tensor.shape)}"
            )
    with torch_threads():  # one thread, as everywhere in the parent: forked workers must not inherit a pool
        for key, tensor in state.items():
            if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
                raise CheckpointError(f"{path / WEIGHTS_FILE}: tensor {key!r} holds nan or inf values")
        net.load_state_dict(state)
    net.eval()
    return net
